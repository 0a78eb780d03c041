//! The `raychain` binary as a user runs it.

use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn raychain(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_raychain"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("raychain runs")
}

fn scenes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn readme_render_command_writes_the_picture_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let out = raychain(
        &[
            "render",
            scene.to_str().unwrap(),
            "--sim",
            "8",
            "-o",
            "whitted.png",
            "--stats-json",
            "stats.json",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let (w, h, rgb) = host_tool::output::read_png(&dir.path().join("whitted.png")).unwrap();
    assert_eq!((w, h, rgb.len()), (320, 240, 320 * 240 * 3));
    let stats: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("stats.json")).unwrap()).unwrap();
    assert_eq!(stats["pixels"], 320 * 240);
    assert!(stats["wall_s"].as_f64().unwrap() > 0.0);
    let nodes = stats["nodes"].as_array().unwrap();
    assert_eq!(nodes.len(), 8);
    for key in ["id", "patches", "pixels", "busy"] {
        assert!(nodes.iter().all(|n| !n[key].is_null()), "nodes[].{key}");
    }
    // The boards rendered it, not the host filling in for a chain that
    // failed (its picture would be the same).
    let by_nodes: u64 = nodes.iter().map(|n| n["pixels"].as_u64().unwrap()).sum();
    assert_eq!(by_nodes, 320 * 240, "{}", stats["faults"]);
    assert_eq!(stats["faults"]["rendered_by_host"], 0, "{}", stats["faults"]);
    let links = stats["links"].as_array().unwrap();
    assert_eq!(links.len(), 8);
    for key in ["from", "to", "bytes_down", "bytes_up", "frames_dropped"] {
        assert!(links.iter().all(|l| !l[key].is_null()), "links[].{key}");
    }
    let table = text(&out.stdout);
    assert!(table.contains("patches") && table.contains("bytes up"), "{table}");
    // Nothing half-written is left beside the output.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .filter(|n| n.to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn scan_lists_the_chain() {
    let out = raychain(&["scan", "--sim", "5"], Path::new("."));
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.starts_with("5 node(s)"), "{stdout}");
    let ids: Vec<&str> = stdout
        .lines()
        .skip(2)
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(ids, ["0", "1", "2", "3", "4"]);
}

#[test]
fn a_reader_that_goes_away_stops_raychain_quietly() {
    // `raychain scan | head -0`: the pipe is closed before the first line.
    let mut child = Command::new(env!("CARGO_BIN_EXE_raychain"))
        .args(["scan", "--sim", "4"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("raychain runs");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = text(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    // As a filter killed by SIGPIPE: 128 + 13.
    assert_eq!(out.status.code(), Some(141), "{stderr}");
}

#[test]
fn bad_scene_file_names_file_line_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read_to_string(scenes().join("whitted.toml")).unwrap();
    let bad = good.replacen("radius = 1.3", "radius = -1.3", 1);
    let line = bad.lines().position(|l| l.contains("radius = -1.3")).unwrap() + 1;
    std::fs::write(dir.path().join("bad.toml"), bad).unwrap();
    let out = raychain(&["render", "bad.toml", "--sim", "1", "-o", "bad.png"], dir.path());
    assert_eq!(out.status.code(), Some(1));
    let err = text(&out.stderr);
    assert!(
        err.contains(&format!("bad.toml:{line}: sphere[0].radius: must be positive")),
        "{err}"
    );
    assert!(!dir.path().join("bad.png").exists(), "no output for a bad scene");
}

#[test]
fn missing_scene_file_is_a_clear_error() {
    let out = raychain(&["render", "nope.toml", "--sim", "1"], Path::new("."));
    assert_eq!(out.status.code(), Some(1));
    assert!(
        text(&out.stderr).contains("nope.toml: cannot read"),
        "{}",
        text(&out.stderr)
    );
}

#[test]
fn progressive_png_leaves_a_complete_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let args = [
        "render",
        scene.to_str().unwrap(),
        "--sim",
        "2",
        "--size",
        "48x32",
        "--progressive-png",
    ];
    let out = raychain(&[&args[..], &["-o", "p.png"]].concat(), dir.path());
    assert!(out.status.success(), "{}", text(&out.stderr));
    let plain = raychain(
        &[
            "render",
            scene.to_str().unwrap(),
            "--sim",
            "1",
            "--size",
            "48x32",
            "-o",
            "q.png",
        ],
        dir.path(),
    );
    assert!(plain.status.success());
    assert_eq!(
        std::fs::read(dir.path().join("p.png")).unwrap(),
        std::fs::read(dir.path().join("q.png")).unwrap()
    );
}

#[test]
fn serve_then_render_over_the_port() {
    use std::io::BufRead;
    let mut server = Command::new(env!("CARGO_BIN_EXE_raychain"))
        .args(["serve", "--sim", "2"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut path = String::new();
    std::io::BufReader::new(server.stdout.take().unwrap())
        .read_line(&mut path)
        .unwrap();
    let path = path.trim().to_owned();
    let dir = tempfile::tempdir().unwrap();
    let scan = raychain(&["scan", "--port", &path], dir.path());
    let scene = scenes().join("whitted.toml");
    let render = raychain(
        &[
            "render",
            scene.to_str().unwrap(),
            "--port",
            &path,
            "--size",
            "32x24",
            "-o",
            "p.png",
        ],
        dir.path(),
    );
    let _ = server.kill();
    let _ = server.wait();
    assert!(scan.status.success(), "{}", text(&scan.stderr));
    assert!(text(&scan.stdout).starts_with("2 node(s)"), "{}", text(&scan.stdout));
    assert!(render.status.success(), "{}", text(&render.stderr));
    // The picture that came over the port is the one a simulated chain makes.
    let sim = raychain(
        &[
            "render",
            scene.to_str().unwrap(),
            "--sim",
            "1",
            "--size",
            "32x24",
            "-o",
            "q.png",
        ],
        dir.path(),
    );
    assert!(sim.status.success(), "{}", text(&sim.stderr));
    assert!(
        std::fs::read(dir.path().join("p.png")).unwrap() == std::fs::read(dir.path().join("q.png")).unwrap(),
        "the render over the port differs from --sim 1"
    );
}

#[test]
fn bench_scaling_writes_one_json_object_a_run_and_a_chart() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let out = raychain(
        &[
            "bench",
            "scaling",
            scene.to_str().unwrap(),
            "--size",
            "48x32",
            "--nodes",
            "1,2,4",
            "--unbuffered",
            "--json",
            "s.json",
            "-o",
            "s.svg",
        ],
        dir.path(),
    );
    let chart_font = host_tool::chart::load_font().is_ok();
    if !chart_font {
        // Without the font the chart is refused, after the figures are written.
        assert!(text(&out.stderr).contains("DejaVu"), "{}", text(&out.stderr));
    } else {
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert!(std::fs::metadata(dir.path().join("s.png")).unwrap().len() > 1000);
    }
    let runs: Vec<serde_json::Value> =
        serde_json::from_slice(&std::fs::read(dir.path().join("s.json")).unwrap()).unwrap();
    // Buffered and unbuffered, three chain sizes each.
    assert_eq!(runs.len(), 6);
    for r in &runs {
        for key in ["nodes", "virtual_s", "speedup", "efficiency", "buffered"] {
            assert!(!r[key].is_null(), "{key} missing from {r}");
        }
        let (s, n) = (r["speedup"].as_f64().unwrap(), r["nodes"].as_f64().unwrap());
        assert!(s > 0.5 && s <= n * 1.01, "{r}");
        assert!((r["efficiency"].as_f64().unwrap() - s / n).abs() < 1e-9);
    }
    assert_eq!(runs.iter().filter(|r| r["buffered"] == true).count(), 3);
    // A bad chain size is refused with a reason.
    let bad = raychain(
        &["bench", "scaling", scene.to_str().unwrap(), "--nodes", "0,2"],
        dir.path(),
    );
    assert!(
        !bad.status.success() && text(&bad.stderr).contains("--nodes"),
        "{}",
        text(&bad.stderr)
    );
}

#[test]
fn bench_timeline_accounts_for_every_result_byte_and_every_node() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let args = [
        "bench",
        "timeline",
        scene.to_str().unwrap(),
        "--size",
        "64x48",
        "--nodes",
        "6",
        "--groups",
        "3",
        "--json",
        "t.json",
        "-o",
        "t.svg",
    ];
    let out = raychain(&args, dir.path());
    if host_tool::chart::load_font().is_ok() {
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert!(std::fs::metadata(dir.path().join("t.png")).unwrap().len() > 1000);
    } else {
        // Without the font the chart is refused, after the figures are written.
        assert!(text(&out.stderr).contains("DejaVu"), "{}", text(&out.stderr));
    }
    let t: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.path().join("t.json")).unwrap()).unwrap();
    let f = |key: &str| t[key].as_f64().unwrap();
    // Nothing beats spreading the compute evenly, nor the link carrying these results.
    assert!(f("span_s") >= f("compute_s") && f("span_s") >= f("link_s"), "{t}");
    assert!(f("free_links_s") >= f("compute_s"), "{t}");
    // Every result frame is in some bucket: their link time is what the buckets add up to.
    let use_s: f64 = t["link_use"]
        .as_array()
        .unwrap()
        .iter()
        .map(|u| u.as_f64().unwrap())
        .sum::<f64>()
        * f("bucket_s");
    assert!(use_s > 0.0 && use_s <= f("link_s"), "{t}");
    let groups = t["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 3);
    assert_eq!(
        (groups[0]["from"].as_u64(), groups[2]["to"].as_u64()),
        (Some(0), Some(5))
    );
    // 64x48 at 16x16 is 12 patches, some cut: every one is some group's.
    let patches: u64 = groups.iter().map(|g| g["patches"].as_u64().unwrap()).sum();
    assert!(patches >= 12, "{t}");
    assert!(
        groups
            .iter()
            .all(|g| (0.0..=1.0).contains(&g["busy"].as_f64().unwrap())),
        "{t}"
    );
    assert!(text(&out.stdout).contains("host link carrying results"));
}

#[test]
fn bad_values_are_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let scene = scene.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (
            &["render", scene, "--sim", "2", "--baud", "0", "-o", "x.png"],
            "--baud must be 300 to 7812500",
        ),
        (&["scan", "--sim", "2", "--baud", "0"], "--baud must be 300 to 7812500"),
        (&["serve", "--sim", "2", "--baud", "0"], "--baud must be 300 to 7812500"),
        (&["serve", "--sim", "100000"], "holds 256 at most"),
        // Options another kind of chain reads are refused, not ignored.
        (
            &["render", scene, "--sim", "2", "--spare-port", "/dev/null"],
            "--spare-port needs --port",
        ),
        (
            &["scan", "--sim", "2", "--host-link", "usb"],
            "--host-link needs --rp2040",
        ),
        (
            &["render", scene, "--sim", "2", "--firmware", "x.elf"],
            "--firmware needs --qemu or --rp2040",
        ),
        // The emulated chain's lines take noise up to a byte in ten.
        (
            &["render", scene, "--rp2040", "2", "--fault", "noise:0.5", "-o", "x.png"],
            "--fault noise:0.5: on --rp2040 at most 0.1",
        ),
        (
            &[
                "render",
                scene,
                "--rp2040",
                "2",
                "--fault",
                "stall:1@1+1",
                "-o",
                "x.png",
            ],
            "faults other than kill and noise needs --sim",
        ),
        // --size replaces the file's size, within the file's limits.
        (
            &["render", scene, "--sim", "2", "--size", "65535x65535", "-o", "x.png"],
            "width must be 1 to 8192, got \"65535\"",
        ),
        (
            &["bench", "timeline", scene, "--size", "8x8193"],
            "height must be 1 to 8192, got \"8193\"",
        ),
        (
            &["bench", "scaling", scene, "--frame-cycles", "18446744073709551615"],
            "is not in 0..=10000000",
        ),
        (
            &["render", scene, "--sim", "2", "-o", "no/such/dir/x.png"],
            "there is no directory no/such/dir",
        ),
        (&["render", scene, "--sim", "500", "-o", "x.png"], "holds 256 at most"),
        (&["bench", "scaling", scene, "--baud", "0"], "--baud must be"),
        (&["bench", "timeline", scene, "--bucket-ms", "0"], "--bucket-ms"),
        (
            &["render", scene, "--sim", "2", "--heartbeat-ms", "200", "-o", "x.png"],
            "--timeout-ms 250 is under two heartbeats (--heartbeat-ms 200)",
        ),
        (
            &["scan", "--sim", "2", "--timeout-ms", "70000"],
            "--timeout-ms at most 65535",
        ),
        // Numbers clap's f64 takes but no clock or ratio can.
        (
            &["render", scene, "--sim", "2", "--stall-timeout", "inf", "-o", "x.png"],
            "expected a number from 0.1 to 86400",
        ),
        (
            &[
                "render",
                scene,
                "--sim-speed",
                "host",
                "--sim-slowdown",
                "nan",
                "-o",
                "x.png",
            ],
            "expected a number from 1 to 1000",
        ),
        (
            &["render", scene, "--target", "0", "-o", "x.png"],
            "expected a share above 0",
        ),
        (
            &["render", scene, "--sim", "4", "--fault", "kill:1@1e30", "-o", "x.png"],
            "at most 1000000",
        ),
        (
            &["render", scene, "--sim", "4", "--fault", "kill:9@1", "-o", "x.png"],
            "--fault names node 9, but the chain's nodes are 0 to 3",
        ),
        (
            &["render", scene, "--patch", "1000", "-o", "x.png"],
            "1000 is not in 1..=32",
        ),
        (&["bench", "ratio", scene, "--nodes", "0"], "at least 1, got 0"),
        (&["bench", "ratio", scene, "--patch", "0"], "0 is not in 1..=32"),
        (
            &["bench", "scaling", scene, "--nodes", "100000"],
            "holds 1024 boards at most",
        ),
        // Where the results go, before the work.
        (
            &["reference", scene, "-o", "no/such/dir/x.png"],
            "there is no directory no/such/dir",
        ),
        (&["reference", scene, "-o", "x.txt"], "x.txt must end in .png"),
        (
            &["bench", "scaling", scene, "-o", "x.png"],
            "the chart x.png must end in .svg",
        ),
        (
            &["bench", "ratio", scene, "--json", "no/such/dir/x.json"],
            "there is no directory no/such/dir",
        ),
        (
            &["render", scene, "--sim", "1", "--stats-json", "stats.txt"],
            "--stats-json stats.txt must end in .json",
        ),
        (
            &["bench", "calibrate", "--on", "rp2040", scene, "-o", "model.toml"],
            "the model model.toml must end in .json",
        ),
    ];
    for (args, says) in cases {
        // Refused up front: the render (seconds) never started, and a
        // command that took its bad value (`serve` runs until stopped) is
        // stopped, not waited for.
        let mut child = Command::new(env!("CARGO_BIN_EXE_raychain"))
            .args(*args)
            .current_dir(dir.path())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("raychain runs");
        let started = std::time::Instant::now();
        while child.try_wait().unwrap().is_none() {
            if started.elapsed() > std::time::Duration::from_secs(5) {
                child.kill().unwrap();
                panic!("{args:?} was still running after 5 s");
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let out = child.wait_with_output().unwrap();
        let err = text(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    }
    assert!(!dir.path().join("x.png").exists());
}

#[test]
fn an_output_never_takes_the_place_of_a_directory_a_fifo_or_another_output() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scenes().join("whitted.toml");
    let scene = scene.to_str().unwrap();
    std::fs::create_dir(dir.path().join("taken.png")).unwrap();
    let fifo = dir.path().join("fifo.json");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    std::os::unix::fs::symlink("x.png", dir.path().join("same.json")).unwrap();
    let small = ["render", scene, "--sim", "2", "--size", "16x16", "--no-preview"];
    let cases: [(&[&str], &str); 3] = [
        (&["-o", "taken.png"], "cannot write taken.png: it is a directory"),
        (
            &["-o", "x.png", "--stats-json", "fifo.json"],
            "cannot write fifo.json: it is not a plain file",
        ),
        // Through a symbolic link, the same file.
        (
            &["-o", "x.png", "--stats-json", "same.json"],
            "same.json is given as both the output and --stats-json",
        ),
    ];
    for (args, says) in cases {
        let out = raychain(&[&small[..], args].concat(), dir.path());
        let err = text(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    }
    // Nothing written, nothing replaced, no temporary file left.
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    let mut left = left;
    left.sort();
    assert_eq!(left, ["fifo.json", "same.json", "taken.png"]);
    assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
    // Nor over what it reads: the scene, by its own name or through a link.
    let copy = dir.path().join("scene.png");
    std::fs::copy(scene, &copy).unwrap();
    std::os::unix::fs::symlink("whitted.toml", dir.path().join("onto-scene.png")).unwrap();
    std::fs::copy(scene, dir.path().join("whitted.toml")).unwrap();
    for (args, says) in [
        (
            ["render", "scene.png", "-o", "scene.png"],
            "scene.png would be written as the output over the scene scene.png",
        ),
        (
            ["render", "whitted.toml", "-o", "onto-scene.png"],
            "onto-scene.png would be written as the output over the scene whitted.toml",
        ),
    ] {
        let out = raychain(&[&args[..], &small[2..]].concat(), dir.path());
        let err = text(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read(&copy).unwrap(), std::fs::read(scene).unwrap());
    assert_eq!(
        std::fs::read(dir.path().join("whitted.toml")).unwrap(),
        std::fs::read(scene).unwrap()
    );
    // A symbolic link is written through: it stays a link, to the picture.
    std::os::unix::fs::symlink("real.png", dir.path().join("link.png")).unwrap();
    let out = raychain(&[&small[..], &["-o", "link.png"]].concat(), dir.path());
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(std::fs::symlink_metadata(dir.path().join("link.png"))
        .unwrap()
        .file_type()
        .is_symlink());
    let (w, h, _) = host_tool::output::read_png(&dir.path().join("real.png")).unwrap();
    assert_eq!((w, h), (16, 16));
}
