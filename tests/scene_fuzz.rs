//! Scene files fuzzed: every bundled scene, its numbers replaced by NaN,
//! infinities, huge and negative values, its lines deleted, duplicated and
//! cut short. Loading never panics, returns at once, and every non-finite
//! or absurd number is refused naming the file, the line and the field.
//!
//! Bounded: a few thousand loads, about a second. The random part has a
//! fixed seed, so `cargo test` is the same every run; set
//! `PROPTEST_RNG_SEED` to explore others, `PROPTEST_CASES` for more.

use host_tool::scene::{Scene, SceneError};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestCaseError, TestRunner};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// What replaces a number.
const VALUES: &[&str] = &[
    "nan",
    "+nan",
    "-nan",
    "inf",
    "+inf",
    "-inf",
    "1e30",
    "-1e30",
    "1e300",
    "99999999999",
    "0",
    "-1.5",
    "-0.0",
    "17",
];

/// Values the scene format must refuse wherever they stand: not finite, or
/// outside every field's range.
fn always_refused(v: &str) -> bool {
    !matches!(v, "0" | "-1.5" | "-0.0" | "17")
}

fn non_finite(v: &str) -> bool {
    matches!(v.trim_start_matches(['+', '-']), "nan" | "inf")
}

/// Loading is pure parsing: anything slower than this is a hang.
const BOUND: Duration = Duration::from_secs(1);

/// A number (or `nan`/`inf`) in a value: where, and the key it belongs to.
#[derive(Debug, Clone)]
struct Token {
    line: usize,
    /// Byte range within the line.
    at: std::ops::Range<usize>,
    key: String,
}

/// The numbers written as values in `text`: not in comments, strings or
/// table headers.
fn tokens(text: &str) -> Vec<Token> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let b = line.as_bytes();
        let Some(eq) = line.find('=') else { continue };
        if line.trim_start().starts_with(['#', '[']) {
            continue;
        }
        let mut key_start = 0;
        let mut key = line[..eq].trim().to_owned();
        let mut i = eq + 1;
        let mut in_string = false;
        while i < b.len() {
            let c = b[i];
            if in_string {
                in_string = c != b'"';
                i += 1;
                continue;
            }
            match c {
                b'"' => in_string = true,
                b'#' => break,
                b'=' => key = line[key_start..i].trim().to_owned(),
                b'{' | b',' => key_start = i + 1,
                _ => {}
            }
            let starts = c.is_ascii_digit()
                || (matches!(c, b'+' | b'-') && i + 1 < b.len() && b[i + 1].is_ascii_alphanumeric())
                || line[i..].starts_with("nan")
                || line[i..].starts_with("inf");
            let after_word = i > 0 && (b[i - 1].is_ascii_alphanumeric() || matches!(b[i - 1], b'_' | b'.'));
            if starts && !after_word {
                let end = (i + 1..=b.len())
                    .find(|&j| j == b.len() || !(b[j].is_ascii_alphanumeric() || matches!(b[j], b'.' | b'+' | b'-')))
                    .unwrap();
                out.push(Token {
                    line: n + 1,
                    at: i..end,
                    key: key.clone(),
                });
                i = end;
                continue;
            }
            i += 1;
        }
    }
    out
}

/// `text` with token `t` replaced by `value`.
fn replace(text: &str, t: &Token, value: &str) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    lines[t.line - 1].replace_range(t.at.clone(), value);
    lines.join("\n") + "\n"
}

fn bundled() -> Vec<(String, String)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
    let mut scenes: Vec<(String, String)> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .map(|p| {
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            (name, std::fs::read_to_string(&p).unwrap())
        })
        .collect();
    scenes.sort();
    assert!(scenes.len() >= 3, "bundled scenes: {scenes:?}");
    scenes
}

/// Where the mutated files go: a RAM disk where there is one, as thousands
/// of writes to a loaded disk take longer than all the parsing.
fn scratch() -> tempfile::TempDir {
    let shm = Path::new("/dev/shm");
    match shm.is_dir() {
        true => tempfile::tempdir_in(shm).or_else(|_| tempfile::tempdir()).unwrap(),
        false => tempfile::tempdir().unwrap(),
    }
}

/// Writes `text` as `name` in `dir` and loads it, within [`BOUND`].
fn load(dir: &Path, name: &str, text: &str) -> (PathBuf, Result<Scene, SceneError>) {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    let start = Instant::now();
    let result = Scene::load(&path);
    let took = start.elapsed();
    assert!(took < BOUND, "{name}: loading took {took:?}:\n{text}");
    (path, result)
}

/// Whether the error says file:line: field: and, if given, that line and a
/// field ending in `key` (or `key[i]`).
fn names_place(e: &SceneError, path: &Path, want: Option<(usize, &str)>) -> Result<(), String> {
    let (Some(line), Some(field)) = (e.line, e.field.as_deref()) else {
        return Err(format!("no line or field in: {e}"));
    };
    if !e
        .to_string()
        .starts_with(&format!("{}:{line}: {field}: ", path.display()))
    {
        return Err(format!("not file:line: field: in: {e}"));
    }
    if let Some((want_line, key)) = want {
        let leaf = field.rsplit('.').next().unwrap();
        let leaf = leaf.split('[').next().unwrap();
        if line != want_line || leaf != key {
            return Err(format!("expected line {want_line}, field …{key}, got: {e}"));
        }
    }
    Ok(())
}

/// If a scene loads, nothing non-finite reached its world.
fn world_is_finite(s: &Scene) -> Result<(), String> {
    let w = s
        .world_as_written(protocol::NumberFormat::F32)
        .map_err(|e| e.to_string())?;
    let c = &w.camera;
    let mut all: Vec<f32> = [c.eye, c.forward, c.right, c.up, w.background, w.ambient].concat();
    all.extend([w.adaptive, w.epsilon, w.epsilon_rel]);
    for m in &w.materials {
        all.extend(m.color);
        all.extend([m.diffuse, m.specular, m.reflect, m.transmit, m.ior]);
        if let Some(ch) = &m.checker {
            all.extend(ch.color);
            all.push(ch.size);
        }
    }
    for s in &w.spheres {
        all.extend(s.center);
        all.push(s.radius);
    }
    for p in &w.planes {
        all.extend(p.point);
        all.extend(p.normal);
    }
    for l in &w.lights {
        all.extend(l.position);
        all.extend(l.color);
    }
    match all.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(format!("{x} in the world")),
        None => Ok(()),
    }
}

#[test]
fn bundled_scenes_load_and_have_numbers_to_break() {
    let dir = scratch();
    for (name, text) in bundled() {
        let (_, r) = load(dir.path(), &name, &text);
        r.unwrap_or_else(|e| panic!("{e}"));
        assert!(tokens(&text).len() >= 20, "{name}: {:?}", tokens(&text));
        // The tokenizer sees values, not comments.
        assert!(tokens(&text)
            .iter()
            .all(|t| !text.lines().nth(t.line - 1).unwrap().trim().starts_with('#')));
    }
}

/// Every number of every bundled scene, replaced in turn by every value:
/// each non-finite or out-of-every-range one is refused at its own line,
/// naming its own field.
#[test]
fn every_number_replaced_by_every_bad_value_is_refused_where_it_stands() {
    let dir = scratch();
    let mut loads = 0;
    for (name, text) in bundled() {
        for t in tokens(&text) {
            for &v in VALUES {
                let mutated = replace(&text, &t, v);
                let (path, r) = load(dir.path(), &name, &mutated);
                loads += 1;
                let line = mutated.lines().nth(t.line - 1).unwrap();
                match r {
                    Ok(s) => {
                        assert!(!always_refused(v), "{name}:{}: `{line}` was accepted", t.line);
                        world_is_finite(&s).unwrap_or_else(|e| panic!("{name}:{}: `{line}`: {e}", t.line));
                    }
                    Err(e) if always_refused(v) => {
                        names_place(&e, &path, Some((t.line, &t.key))).unwrap_or_else(|why| panic!("`{line}`: {why}"))
                    }
                    Err(e) => names_place(&e, &path, None).unwrap_or_else(|why| panic!("`{line}`: {why}")),
                }
            }
        }
    }
    eprintln!("{loads} single replacements");
}

#[derive(Debug, Clone)]
enum Mutation {
    /// Replace the nth number (mod their count) by `VALUES[v]`.
    Replace(usize, usize),
    /// Delete the nth line.
    Delete(usize),
    /// Write the nth line twice.
    Duplicate(usize),
    /// Cut the file at the nth byte.
    Truncate(usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        4 => (any::<usize>(), 0..VALUES.len()).prop_map(|(n, v)| Mutation::Replace(n, v)),
        1 => any::<usize>().prop_map(Mutation::Delete),
        1 => any::<usize>().prop_map(Mutation::Duplicate),
        1 => any::<usize>().prop_map(Mutation::Truncate),
    ]
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut lines: Vec<&str> = text.lines().collect();
    match *m {
        Mutation::Replace(n, v) => {
            let ts = tokens(text);
            if ts.is_empty() {
                return text.to_owned();
            }
            replace(text, &ts[n % ts.len()], VALUES[v])
        }
        Mutation::Delete(_) | Mutation::Duplicate(_) if lines.is_empty() => text.to_owned(),
        Mutation::Delete(n) => {
            lines.remove(n % lines.len());
            lines.join("\n") + "\n"
        }
        Mutation::Duplicate(n) => {
            let at = n % lines.len();
            lines.insert(at, lines[at]);
            lines.join("\n") + "\n"
        }
        Mutation::Truncate(n) => {
            let mut at = n % (text.len() + 1);
            while !text.is_char_boundary(at) {
                at -= 1;
            }
            text[..at].to_owned()
        }
    }
}

/// Up to four mutations of any kind on any bundled scene.
#[test]
fn mutated_scenes_never_panic_and_never_let_a_non_finite_number_in() {
    let scenes = bundled();
    let dir = scratch();
    let mut config = Config {
        cases: 3000,
        failure_persistence: None,
        ..Config::default()
    };
    if std::env::var_os("PROPTEST_RNG_SEED").is_none() {
        config.rng_seed = RngSeed::Fixed(13);
    }
    if let Some(cases) = std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()) {
        config.cases = cases;
    }
    let start = Instant::now();
    let strategy = (0..scenes.len(), prop::collection::vec(mutation(), 1..=4));
    TestRunner::new(config)
        .run(&strategy, |(i, mutations)| {
            let (name, text) = &scenes[i];
            let mutated = mutations.iter().fold(text.clone(), |t, m| apply(&t, m));
            let (path, r) = load(dir.path(), name, &mutated);
            let fail = |why: String| TestCaseError::fail(format!("{why}\n--- {name} after {mutations:?}:\n{mutated}"));
            // Did a non-finite value end up where a number goes?
            let has_non_finite = tokens(&mutated).iter().any(|t| {
                let line = mutated.lines().nth(t.line - 1).unwrap();
                non_finite(&line[t.at.clone()])
            });
            let only_replaced = mutations.iter().all(|m| matches!(m, Mutation::Replace(..)));
            match r {
                Ok(_) if has_non_finite => Err(fail("a non-finite number was accepted".into())),
                Ok(s) => world_is_finite(&s).map_err(fail),
                Err(e) => {
                    if !e.to_string().starts_with(&path.display().to_string()) {
                        return Err(fail(format!("the error does not name the file: {e}")));
                    }
                    // Numbers changed, shape kept: every refusal names line and field.
                    // (A deleted, doubled or cut line may be refused first for
                    // the shape: a missing [camera] has no line.)
                    if only_replaced {
                        names_place(&e, &path, None).map_err(fail)?;
                    }
                    Ok(())
                }
            }
        })
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!("random mutations: {:?}", start.elapsed());
}
