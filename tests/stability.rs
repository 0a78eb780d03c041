//! Stability where methods fail: every number format either renders each
//! case within its accuracy bound or is refused by the fitting step, and no
//! picture is ever NaN or silently wrong.

use host_tool::fit::DEFAULT_TARGET;
use host_tool::quality::{compare, f32_radiance_is_finite, host_render, naive_f32_render, reference};
use host_tool::scene::Scene;
use protocol::NumberFormat;
use std::path::Path;
use system_tests::*;

/// The accuracy bounds: PSNR against the f64 reference.
fn bound(n: NumberFormat) -> f64 {
    match n {
        NumberFormat::F32 => 50.0,
        NumberFormat::Fixed16 => 40.0,
    }
}

#[derive(Debug, PartialEq)]
enum Verdict {
    Within(f64),
    Refused,
}

/// Judges every format on `scene`; panics if one is accepted and misses its
/// bound, or if every format is refused (then the case has tested nothing).
fn judge(case: &str, scene: &Scene) -> [Verdict; 2] {
    let truth = reference(&scene.world(NumberFormat::F32).unwrap()).unwrap();
    let v =
        [NumberFormat::F32, NumberFormat::Fixed16].map(|n| match scene.number_format(Some(n), DEFAULT_TARGET, false) {
            Err(e) => {
                let why = e.to_string();
                // It names the format, and says by how much it misses or why it cannot.
                assert!(
                    why.contains(&format!("{n:?}"))
                        && (why.contains("predicted") || why.contains("cannot place") || why.contains("cannot tell")),
                    "{case}: refusal says too little: {why}"
                );
                Verdict::Refused
            }
            Ok(_) => {
                let world = scene.world(n).unwrap();
                if n == NumberFormat::F32 {
                    assert!(
                        f32_radiance_is_finite(&world).unwrap(),
                        "{case}: NaN or infinity in f32"
                    );
                }
                let psnr = compare(&truth, &host_render(&world).unwrap(), None).unwrap().psnr_db;
                assert!(
                    psnr >= bound(n),
                    "{case}: {n:?} accepted but only {psnr:.1} dB (bound {} dB)",
                    bound(n)
                );
                Verdict::Within(psnr)
            }
        });
    // Shown with --nocapture: the table in the README.
    eprintln!("verdict | {case} | {:?} | {:?}", v[0], v[1]);
    assert!(
        v.iter().any(|v| matches!(v, Verdict::Within(_))),
        "{case}: every format refused, so nothing was rendered to judge: {v:?}"
    );
    v
}

fn parse(text: &str) -> Scene {
    Scene::parse(Path::new("case.toml"), text.to_owned()).unwrap()
}

const IMAGE: &str = "[image]\nwidth = 48\nheight = 36\n";

#[test]
fn uniform_scaling_from_1e_minus_3_to_1e4() {
    for k in [1e-3, 1e-2, 0.1, 1.0, 10.0, 100.0, 1e3, 1e4] {
        let mut s = load_scene("whitted.toml", Some((48, 36)));
        s.scale(k);
        let v = judge(&format!("whitted scaled by {k}"), &s);
        // Fitting makes scale irrelevant: both formats are accepted everywhere.
        assert!(
            matches!(v, [Verdict::Within(_), Verdict::Within(_)]),
            "scale {k}: {v:?}"
        );
    }
}

#[test]
fn fitting_is_what_saves_fixed_point_at_large_scales() {
    let mut s = load_scene("whitted.toml", Some((48, 36)));
    s.scale(1e3);
    let truth = reference(&s.world(NumberFormat::F32).unwrap()).unwrap();
    // The same scene sent to Q16.16 as written: coordinates beyond ±32768 saturate.
    let mut unfitted = s.world_as_written(NumberFormat::Fixed16).unwrap();
    unfitted.epsilon = s.world(NumberFormat::Fixed16).unwrap().epsilon;
    let psnr = compare(&truth, &host_render(&unfitted).unwrap(), None).unwrap().psnr_db;
    assert!(
        psnr < 20.0,
        "unfitted Q16.16 at scale 1000 should be wrong, got {psnr:.1} dB"
    );
}

fn far_sphere(d: f64) -> String {
    // Radius 1 at distance d, framed to fill half the picture.
    let fov = (4.0 * (1.0 / d).atan()).to_degrees();
    format!(
        "{IMAGE}[camera]\neye = [0, 0, {}]\nlook_at = [0, 0, 0]\nfov = {fov}\n\
         [materials.red]\ncolor = [1, 0.2, 0.1]\nspecular = 0.5\nshininess = 16\n\
         [[sphere]]\ncenter = [0, 0, 0]\nradius = 1\nmaterial = \"red\"\n\
         [[light]]\nposition = [{d}, {d}, {}]\n",
        -d, -d
    )
}

#[test]
fn small_sphere_far_away() {
    for d in [3.0, 10.0, 100.0, 1e3, 1e4] {
        let s = parse(&far_sphere(d));
        let v = judge(&format!("r=1 at D={d}"), &s);
        assert!(matches!(v[0], Verdict::Within(_)), "f32 must manage D={d}: {v:?}");
    }
    // Fixed point cannot resolve r = 1 at 1e4: refused, not rendered wrong.
    assert_eq!(judge("r=1 at D=1e4", &parse(&far_sphere(1e4)))[1], Verdict::Refused);
}

#[test]
fn a_field_of_view_too_narrow_for_a_format_is_refused_not_drawn_in_blocks() {
    // The sphere at D = 10 framed ever tighter: at 0.01 degrees Q16.16's
    // rays would step in blocks of pixels, at 1e-201 every ray is one.
    let narrow = |fov: &str| {
        parse(&far_sphere(10.0).replacen(
            &format!("fov = {}", (4.0f64 * 0.1f64.atan()).to_degrees()),
            &format!("fov = {fov}"),
            1,
        ))
    };
    assert_eq!(judge("fov 0.01 degrees", &narrow("0.01"))[1], Verdict::Refused);
    let none = narrow("1e-201")
        .number_format(None, DEFAULT_TARGET, false)
        .unwrap_err()
        .to_string();
    assert!(
        none.contains("F32 cannot tell neighbouring samples' rays apart") && none.contains("camera.fov at line 7"),
        "{none}"
    );
}

#[test]
fn the_robust_quadratic_is_what_saves_f32_far_away() {
    let s = parse(&far_sphere(1e4));
    let world = s.world(NumberFormat::F32).unwrap();
    let truth = reference(&world).unwrap();
    let robust = compare(&truth, &host_render(&world).unwrap(), None).unwrap().psnr_db;
    let naive = compare(&truth, &naive_f32_render(&world).unwrap(), None)
        .unwrap()
        .psnr_db;
    assert!(
        robust >= 50.0 && naive < 35.0,
        "robust {robust:.1} dB, textbook {naive:.1} dB"
    );
}

#[test]
fn huge_ground_sphere_from_just_above() {
    let text = format!(
        "{IMAGE}[camera]\neye = [0, 1, 0]\nlook_at = [0, 0.8, 10]\nfov = 60\n\
         [materials.ground]\ncolor = [0.3, 0.7, 0.3]\n\
         [materials.ball]\ncolor = [0.9, 0.9, 0.2]\nreflect = 0.3\n\
         [[sphere]]\ncenter = [0, -10000, 0]\nradius = 10000\nmaterial = \"ground\"\n\
         [[sphere]]\ncenter = [0, 1, 8]\nradius = 1\nmaterial = \"ball\"\n\
         [[light]]\nposition = [20, 50, -10]\n"
    );
    let v = judge("ground sphere r=1e4", &parse(&text));
    assert!(matches!(v[0], Verdict::Within(_)), "{v:?}");
}

#[test]
fn grazing_rays_along_a_floor() {
    let text = format!(
        "{IMAGE}[camera]\neye = [0, 0.05, -5]\nlook_at = [0, 0.05, 5]\nfov = 50\n\
         [materials.floor]\ncolor = [0.9, 0.9, 0.9]\nchecker = {{ color = [0.1, 0.1, 0.4], size = 1.0 }}\n\
         [materials.ball]\ncolor = [0.8, 0.3, 0.3]\n\
         [[plane]]\npoint = [0, 0, 0]\nnormal = [0, 1, 0]\nmaterial = \"floor\"\n\
         [[sphere]]\ncenter = [0, 0.5, 3]\nradius = 0.5\nmaterial = \"ball\"\n\
         [[light]]\nposition = [2, 4, -3]\n"
    );
    let v = judge("grazing", &parse(&text));
    assert!(matches!(v[0], Verdict::Within(_)), "{v:?}");
}

/// A glass ball over a plain floor (a fine checkerboard seen through glass
/// would test aliasing, not arithmetic).
fn glass_scene(eye: [f64; 3], ior: f64, depth: u8) -> String {
    format!(
        "[image]\nwidth = 48\nheight = 36\nmax_depth = {depth}\nbackground = [0.2, 0.3, 0.6]\n\
         [camera]\neye = [{}, {}, {}]\nlook_at = [0, 0, 4]\nfov = 70\n\
         [materials.glass]\ncolor = [1, 1, 1]\ndiffuse = 0\nspecular = 0.5\nshininess = 64\nreflect = 0.1\ntransmit = 0.9\nior = {ior}\n\
         [materials.floor]\ncolor = [0.9, 0.2, 0.2]\n\
         [materials.ball]\ncolor = [0.2, 0.8, 0.3]\nspecular = 0.4\nshininess = 16\n\
         [[sphere]]\ncenter = [0, 0, 0]\nradius = 2\nmaterial = \"glass\"\n\
         [[sphere]]\ncenter = [1.5, -2, 5]\nradius = 1\nmaterial = \"ball\"\n\
         [[plane]]\npoint = [0, -3, 0]\nnormal = [0, 1, 0]\nmaterial = \"floor\"\n\
         [[light]]\nposition = [5, 8, -6]\n",
        eye[0], eye[1], eye[2]
    )
}

#[test]
fn camera_inside_a_glass_sphere() {
    let v = judge("inside glass", &parse(&glass_scene([0.0, 0.0, 0.0], 1.5, 6)));
    assert!(matches!(v[0], Verdict::Within(_)), "{v:?}");
}

#[test]
fn total_internal_reflection() {
    // Diamond: from inside, rays beyond 24.4° from the normal reflect back.
    let v = judge("TIR", &parse(&glass_scene([0.0, 0.5, -6.0], 2.42, 6)));
    assert!(matches!(v[0], Verdict::Within(_)), "{v:?}");
}

#[test]
fn recursion_at_the_depth_limit() {
    // Two facing mirrors: every bounce reaches the limit.
    let mirrors = |depth: u8| {
        format!(
            "[image]\nwidth = 48\nheight = 36\nmax_depth = {depth}\nbackground = [0.1, 0.1, 0.1]\n\
             [camera]\neye = [0, 0, -1]\nlook_at = [0.2, 0.1, 1]\nfov = 60\n\
             [materials.mirror]\ncolor = [0.9, 0.9, 1]\ndiffuse = 0.1\nreflect = 0.85\n\
             [materials.ball]\ncolor = [1, 0.5, 0.1]\n\
             [[plane]]\npoint = [0, 0, 2]\nnormal = [0, 0, -1]\nmaterial = \"mirror\"\n\
             [[plane]]\npoint = [0, 0, -2]\nnormal = [0, 0, 1]\nmaterial = \"mirror\"\n\
             [[sphere]]\ncenter = [0.5, 0, 0.5]\nradius = 0.3\nmaterial = \"ball\"\n\
             [[light]]\nposition = [0, 1, 0]\n"
        )
    };
    for depth in [0, 1, 6, 16] {
        let v = judge(&format!("mirrors, depth {depth}"), &parse(&mirrors(depth)));
        assert!(matches!(v[0], Verdict::Within(_)), "depth {depth}: {v:?}");
    }
    // The limit is real: deeper recursion changes the picture.
    let render = |d: u8| host_render(&parse(&mirrors(d)).world(NumberFormat::F32).unwrap()).unwrap();
    assert_ne!(render(1), render(6));
}

#[test]
fn auto_picks_the_cheapest_that_meets_the_target() {
    let whitted = load_scene("whitted.toml", None);
    // Without an FPU, fixed point is cheapest where it is accurate enough.
    assert_eq!(
        whitted.number_format(None, DEFAULT_TARGET, false).unwrap(),
        NumberFormat::Fixed16
    );
    assert_eq!(
        parse(&far_sphere(1e4))
            .number_format(None, DEFAULT_TARGET, false)
            .unwrap(),
        NumberFormat::F32
    );
    // With one, f32 is.
    assert_eq!(
        whitted.number_format(None, DEFAULT_TARGET, true).unwrap(),
        NumberFormat::F32
    );
    // A speck a billionth of the scene: nothing resolves it, and the refusal says why.
    let err = parse(&far_sphere(1e9))
        .number_format(None, DEFAULT_TARGET, false)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no number format can render this scene"), "{err}");
}

#[test]
fn fixed_point_is_refused_where_it_cannot_place_the_rays() {
    // 2048 pixels a side at 16×16 samples: sample positions beyond ±32768.
    let mut s = load_scene("whitted.toml", None);
    s.set_size(2048, 16);
    assert!(
        s.number_format(Some(NumberFormat::Fixed16), DEFAULT_TARGET, false)
            .is_ok(),
        "one sample a pixel still fits"
    );
    let text = std::fs::read_to_string(scene_path("whitted.toml"))
        .unwrap()
        .replace("max_depth = 6", "max_depth = 6\nsamples = 16");
    let mut s = parse(&text);
    s.set_size(2048, 16);
    assert!(s
        .number_format(Some(NumberFormat::Fixed16), DEFAULT_TARGET, false)
        .is_err());
    assert_eq!(
        s.number_format(None, DEFAULT_TARGET, false).unwrap(),
        NumberFormat::F32,
        "auto falls back to f32"
    );
}

/// A point light at `k` times the scene's extent, along a diagonal.
fn far_light(k: f64) -> String {
    format!(
        "{IMAGE}[camera]\neye = [0, 1, -5]\nlook_at = [0, 0.5, 0]\n\
         [materials.red]\ncolor = [1, 0.2, 0.1]\nspecular = 0.5\nshininess = 16\n\
         [materials.floor]\ncolor = [0.8, 0.8, 0.8]\nchecker = {{ color = [0.2, 0.2, 0.2], size = 1 }}\n\
         [[sphere]]\ncenter = [0, 1, 0]\nradius = 1\nmaterial = \"red\"\n\
         [[plane]]\npoint = [0, 0, 0]\nnormal = [0, 1, 0]\nmaterial = \"floor\"\n\
         [[light]]\nposition = [{0}, {0}, {1}]\n",
        3.0 * k,
        -3.0 * k
    )
}

#[test]
fn a_point_light_from_1e2_to_1e6_times_the_scenes_extent() {
    for k in [1e2, 1e3, 1e4, 1e5, 1e6] {
        let v = judge(&format!("light at {k:e} x the extent"), &parse(&far_light(k)));
        assert!(
            matches!(v[0], Verdict::Within(_)),
            "f32 must manage a light at {k:e}: {v:?}"
        );
    }
    // Q16.16 cannot square the distance to a light that far: refused with
    // the light named, not rendered wrong.
    let e = parse(&far_light(1e3))
        .number_format(Some(NumberFormat::Fixed16), DEFAULT_TARGET, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot place light[0]"), "{e}");
}

#[test]
fn large_units_far_lights_and_glass_the_way_one_models_the_sun() {
    // Objects near z = 4000 with radii of 100, a grid of them, two lights
    // 1e5 away and a glass sphere in front: Q16.16 rendered this at 30.6 dB
    // without a word before lights were judged.
    let mut text = format!(
        "{IMAGE}max_depth = 6\n[camera]\neye = [0, 300, 3000]\nlook_at = [0, 100, 4000]\nfov = 50\n\
         [materials.matte]\ncolor = [0.8, 0.7, 0.6]\ndiffuse = 0.8\nspecular = 0.2\n\
         [materials.glass]\ncolor = [1, 1, 1]\ndiffuse = 0.02\nspecular = 0.8\nshininess = 200\n\
         reflect = 0.08\ntransmit = 0.9\nior = 1.5\n\
         [[sphere]]\ncenter = [0, 120, 3700]\nradius = 60\nmaterial = \"glass\"\n\
         [[light]]\nposition = [100000, 100000, -50000]\n\
         [[light]]\nposition = [-100000, 80000, 100000]\n"
    );
    for (x, z) in [
        (-250, 4200),
        (0, 4200),
        (250, 4200),
        (-250, 4500),
        (0, 4500),
        (250, 4500),
    ] {
        text += &format!("[[sphere]]\ncenter = [{x}, 100, {z}]\nradius = 100\nmaterial = \"matte\"\n");
    }
    let s = parse(&text);
    let v = judge("large units, far lights, glass", &s);
    assert!(matches!(v[0], Verdict::Within(_)), "{v:?}");
    assert_eq!(v[1], Verdict::Refused, "fixed point is refused, with the light named");
    // And auto, on a board without an FPU, takes f32.
    assert_eq!(s.number_format(None, DEFAULT_TARGET, false).unwrap(), NumberFormat::F32);
}

#[test]
fn a_sun_fits_every_format_at_any_scale() {
    // The far light of the cases above as what it is, a direction: fixed
    // point is no longer refused, at any size of the world.
    for k in [1e-2, 1.0, 1e3] {
        let text = far_light(1.0).replace(
            "[[light]]\nposition = [3, 3, -3]\n",
            "[[sun]]\ndirection = [1, 1, -1]\n",
        );
        let mut s = parse(&text);
        s.scale(k);
        let v = judge(&format!("a sun, world scaled by {k}"), &s);
        assert!(matches!(v, [Verdict::Within(_), Verdict::Within(_)]), "{k}: {v:?}");
    }
}

/// The screen bounds ([`firmware::screen`]) only skip sphere tests that
/// miss: every bundled scene and the hard cases above come out the same,
/// byte for byte, with every sphere tested for every ray, in each number
/// format the fitting accepts for the scene (one it refuses may render
/// garbage either way) and in the f64 reference.
#[test]
fn screen_bounds_change_no_pixel() {
    let mut cases: Vec<(String, Scene)> = ["whitted", "whitted-aa", "glass", "uniform", "sparse"]
        .iter()
        .map(|n| (n.to_string(), load_scene(&format!("{n}.toml"), Some((96, 72)))))
        .collect();
    cases.extend([3.0, 100.0, 1e4].map(|d| (format!("far sphere {d}"), parse(&far_sphere(d)))));
    cases.push(("inside glass".into(), parse(&glass_scene([0.0, 0.0, 0.0], 1.5, 6))));
    cases.push(("TIR".into(), parse(&glass_scene([0.0, 0.5, -6.0], 2.42, 6))));
    let mut culled = 0;
    for (case, scene) in &cases {
        for n in [NumberFormat::F32, NumberFormat::Fixed16] {
            if scene.number_format(Some(n), DEFAULT_TARGET, false).is_err() {
                continue;
            }
            let world = scene.world(n).unwrap();
            let plain = host_tool::quality::unculled_render(&world, false).unwrap();
            assert!(plain == host_render(&world).unwrap(), "{case} in {n:?}");
            culled += 1;
        }
        let world = scene.world(NumberFormat::F32).unwrap();
        let plain = host_tool::quality::unculled_render(&world, true).unwrap();
        assert!(plain == reference(&world).unwrap(), "{case}: the f64 reference");
    }
    assert!(culled >= cases.len(), "too few formats tried: {culled}");
}
