use super::{Scene, SceneError};
use protocol::NumberFormat;
use std::path::Path;

const GOOD: &str = r#"
[camera]
eye = [0, 1, -5]
look_at = [0, 1, 0]

[materials.red]
color = [1, 0, 0]

[[sphere]]
center = [0, 1, 0]
radius = 1
material = "red"

[[light]]
position = [5, 5, -5]
"#;

fn parse(text: &str) -> Result<Scene, SceneError> {
    Scene::parse(Path::new("t.toml"), text.to_owned())
}

#[test]
fn good_scene_parses_with_defaults() {
    let s = parse(GOOD).unwrap();
    let w = s.world(NumberFormat::F32).unwrap();
    assert_eq!((w.width, w.height, w.max_depth), (320, 240, 6));
    assert_eq!(w.spheres.len(), 1);
    assert_eq!(w.materials.len(), 1);
}

#[test]
fn wrong_type_names_line_and_field() {
    let bad = GOOD.replace("radius = 1", "radius = \"big\"");
    let e = parse(&bad).err().unwrap();
    assert_eq!(e.line, Some(11), "{e}");
    assert_eq!(e.field.as_deref(), Some("sphere[0].radius"), "{e}");
    assert!(
        e.to_string().starts_with("t.toml:11: sphere[0].radius: invalid type"),
        "{e}"
    );
}

#[test]
fn unknown_field_is_named() {
    let bad = GOOD.replace("radius = 1", "radius = 1\nradiu = 2");
    let e = parse(&bad).err().unwrap();
    assert_eq!(e.line, Some(12), "{e}");
    assert!(e.message.contains("radiu"), "{e}");
}

#[test]
fn semantic_errors_name_line_and_field() {
    let e = parse(&GOOD.replace("radius = 1", "radius = -1")).err().unwrap();
    assert_eq!(
        (e.line, e.field.as_deref()),
        (Some(11), Some("sphere[0].radius")),
        "{e}"
    );
    let e = parse(&GOOD.replace("material = \"red\"", "material = \"blue\""))
        .err()
        .unwrap();
    assert_eq!(
        (e.line, e.field.as_deref()),
        (Some(12), Some("sphere[0].material")),
        "{e}"
    );
    assert!(e.message.contains("\"blue\"") && e.message.contains("red"), "{e}");
}

#[test]
fn syntax_error_names_line() {
    let e = parse(&GOOD.replace("[[light]]", "[[light]")).err().unwrap();
    assert_eq!(e.line, Some(14), "{e}");
}

#[test]
fn a_key_or_table_given_twice_is_named_with_both_lines() {
    let e = parse(&GOOD.replace("radius = 1", "radius = 1\nradius = 2"))
        .err()
        .unwrap();
    assert_eq!(e.line, Some(12), "{e}");
    assert_eq!(e.message, "key sphere.radius is given twice (first at line 11)", "{e}");
    let e = parse(&GOOD.replace("color = [1, 0, 0]", "color = [1, 0, 0]\ncolor = [0, 1, 0]"))
        .err()
        .unwrap();
    assert_eq!(
        e.message, "key materials.red.color is given twice (first at line 7)",
        "{e}"
    );
    let e = parse(&format!("{GOOD}\n[camera]\nfov = 30\n")).err().unwrap();
    assert_eq!(e.message, "table [camera] is given twice (first at line 2)", "{e}");
    let e = parse(&GOOD.replace("eye = [0, 1, -5]", "eye.x = 1\neye.x = 2"))
        .err()
        .unwrap();
    assert_eq!(e.message, "key camera.eye.x is given twice (first at line 3)", "{e}");
    let e = parse(&GOOD.replace("eye = [0, 1, -5]", "eye = { x = 1, x = 2 }"))
        .err()
        .unwrap();
    assert_eq!(e.message, "key camera.eye.x is given twice", "{e}");
    // A byte-order mark before the first table does not hide its name.
    let e = parse(&format!(
        "\u{feff}{}",
        GOOD.trim_start().replace("radius = 1", "radius = 1\nradius = 2")
    ))
    .err()
    .unwrap();
    assert_eq!(e.message, "key sphere.radius is given twice (first at line 10)", "{e}");
}

#[test]
fn a_file_that_is_not_utf8_is_named_at_its_first_bad_byte() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("latin1.toml");
    let mut bytes = GOOD.replace("material = \"red\"", "material = \"r\u{1}\"").into_bytes();
    let at = bytes.iter().position(|&b| b == 1).unwrap();
    bytes[at] = 0xe9;
    std::fs::write(&path, bytes).unwrap();
    let e = Scene::load(&path).err().unwrap();
    assert_eq!(
        (e.line, e.message.as_str()),
        (Some(12), "column 14: not UTF-8 text"),
        "{e}"
    );
}

#[test]
fn a_literal_of_a_megabyte_is_shown_by_its_ends() {
    let long = format!("-1.{}", "0".repeat(1 << 20));
    let e = parse(&GOOD.replace("radius = 1", &format!("radius = {long}")))
        .err()
        .unwrap();
    assert!(e.message.len() < 200, "{} bytes", e.message.len());
    assert!(
        e.message
            .contains("got -1.0000000000000…0000000000000000 (1048579 characters), -1"),
        "{e}"
    );
}

#[test]
fn a_vector_too_short_to_square_is_not_taken_for_zero() {
    let tiny = GOOD.replace("[camera]", "[camera]\nup = [1e-200, 1e-200, 0]");
    assert!(parse(&tiny).is_ok(), "{:?}", parse(&tiny).err().map(|e| e.to_string()));
}

#[test]
fn a_control_character_is_named_with_its_line_and_column() {
    for c in ['\0', '\u{7}', '\u{1b}', '\u{7f}'] {
        let e = parse(&GOOD.replace("radius = 1", &format!("radius{c} = 1")))
            .err()
            .unwrap();
        assert_eq!(e.line, Some(11), "{e}");
        let want = format!("column 7: control character U+{:04X}; a scene file is text", c as u32);
        assert_eq!(e.message, want, "{e}");
    }
    // Tabs and both line ends are text.
    assert!(parse(&GOOD.replace("radius = 1", "radius\t= 1").replace('\n', "\r\n")).is_ok());
}

#[test]
fn unused_materials_are_not_sent() {
    let s = parse(&format!("{GOOD}\n[materials.unused]\ncolor = [0, 1, 0]\n")).unwrap();
    assert_eq!(s.world(NumberFormat::F32).unwrap().materials.len(), 1);
}

/// Every field written, one a line, so that a test can break any one.
const FULL: &str = r#"
[image]
width = 320
height = 240
samples = 1
adaptive = 0
max_depth = 6
background = [0.1, 0.2, 0.3]
ambient = [0.1, 0.1, 0.1]

[camera]
eye = [0, 1, -5]
look_at = [0, 1, 0]
up = [0, 1, 0]
fov = 45

[materials.red]
color = [1, 0, 0]
diffuse = 0.8
specular = 0.5
shininess = 32
reflect = 0.1
transmit = 0.2
ior = 1.5
checker = { color = [0, 0, 1], size = 1 }

[[sphere]]
center = [0, 1, 0]
radius = 1
material = "red"

[[plane]]
point = [0, 0, 0]
normal = [0, 1, 0]
material = "red"

[[light]]
position = [5, 5, -5]
color = [1, 1, 1]
"#;

/// FULL with `key` in `section` set to `value`, and the line it is on.
fn with(section: &str, key: &str, value: &str) -> (String, usize) {
    let mut lines: Vec<String> = FULL.lines().map(str::to_owned).collect();
    let head = lines.iter().position(|l| l == section).expect(section);
    let at = head
        + lines[head..]
            .iter()
            .position(|l| l.starts_with(&format!("{key} =")))
            .expect(key);
    lines[at] = format!("{key} = {value}");
    (lines.join("\n"), at + 1)
}

#[test]
fn every_field_of_full_is_accepted_and_used() {
    let w = parse(FULL).unwrap().world(NumberFormat::F32).unwrap();
    assert_eq!((w.spheres.len(), w.planes.len(), w.lights.len()), (1, 1, 1));
    assert_eq!(w.background, [0.1, 0.2, 0.3]);
}

/// Each bad number is refused, naming the file, its line and its field,
/// and saying what the field must be and what the file wrote.
#[test]
fn out_of_range_and_non_finite_numbers_are_refused() {
    // section | key = value | the field named | what the message says
    let cases = "
        [image] | width = 0 | image.width | must be 1 to 8192, got 0
        [image] | height = 8193 | image.height | must be 1 to 8192, got 8193
        [image] | width = 100000 | image.width | must be 1 to 8192, got 100000
        [image] | height = -1 | image.height | must be 1 to 8192, got -1
        [image] | samples = 17 | image.samples | must be 1 to 16, got 17
        [image] | samples = 0 | image.samples | got 0
        [image] | adaptive = nan | image.adaptive | must be 0 (off) to 1, got nan
        [image] | adaptive = -0.5 | image.adaptive | got -0.5
        [image] | max_depth = 17 | image.max_depth | must be 0 to 16, got 17
        [image] | background = [1e30, 1e30, 1e30] | image.background[0] | must be 0 to 1, got 1e30
        [image] | ambient = [0.1, nan, 0.1] | image.ambient[1] | got nan
        [camera] | eye = [0, inf, -5] | camera.eye[1] | must be a finite number within ±1e9, got inf
        [camera] | look_at = [0, 1, 2e9] | camera.look_at[2] | got 2e9
        [camera] | up = [nan, 1, 0] | camera.up[0] | got nan
        [camera] | up = [0, 0, 0] | camera.up | must not be zero
        [camera] | up = [0, 0, 3] | camera.up | must not be parallel
        [camera] | fov = 0 | camera.fov | between 0 and 180 degrees, got 0
        [camera] | fov = 180 | camera.fov | got 180
        [camera] | fov = -inf | camera.fov | got -inf
        [materials.red] | color = [nan, nan, nan] | materials.red.color[0] | must be 0 to 1, got nan
        [materials.red] | color = [1, 1.5, 0] | materials.red.color[1] | got 1.5
        [materials.red] | color = [1, 0, -0.1] | materials.red.color[2] | got -0.1
        [materials.red] | diffuse = 2 | materials.red.diffuse | must be 0 to 1, got 2
        [materials.red] | specular = -0.5 | materials.red.specular | got -0.5
        [materials.red] | shininess = 0 | materials.red.shininess | must be 1 to 10000, got 0
        [materials.red] | shininess = 10001 | materials.red.shininess | got 10001
        [materials.red] | reflect = nan | materials.red.reflect | got nan
        [materials.red] | transmit = inf | materials.red.transmit | must be 0 to 1, got inf
        [materials.red] | ior = -inf | materials.red.ior | must be 0.25 to 4, got -inf
        [materials.red] | ior = 0.2 | materials.red.ior | got 0.2
        [materials.red] | ior = 4.5 | materials.red.ior | got 4.5
        [materials.red] | checker = { color = [0, 0, 1], size = nan } | materials.red.checker.size | must be positive (1e-9 to 1e9), got nan
        [materials.red] | checker = { color = [0, 0, 1], size = 0 } | materials.red.checker.size | got 0
        [materials.red] | checker = { color = [0, 2, 1], size = 1 } | materials.red.checker.color[1] | got 2
        [[sphere]] | center = [1e30, 1, 0] | sphere[0].center[0] | got 1e30
        [[sphere]] | radius = -1.3 | sphere[0].radius | must be positive (1e-9 to 1e9), got -1.3
        [[sphere]] | radius = nan | sphere[0].radius | got nan
        [[sphere]] | radius = 1e-10 | sphere[0].radius | got 1e-10
        // Beyond f32: reported as written, not as the inf it became.
        [[sphere]] | radius = 1e300 | sphere[0].radius | got 1e300
        [[plane]] | point = [-inf, 0, 0] | plane[0].point[0] | got -inf
        [[plane]] | normal = [0, nan, 0] | plane[0].normal[1] | got nan
        [[plane]] | normal = [0, 0, 0] | plane[0].normal | must not be zero
        [[light]] | position = [5, 5, -1e30] | light[0].position[2] | got -1e30
        [[light]] | color = [17, 1, 1] | light[0].color[0] | must be 0 to 16, got 17
        [[light]] | color = [1, -1, 1] | light[0].color[1] | got -1
        [[light]] | color = [1, 1, nan] | light[0].color[2] | got nan
        // Integer fields refuse what is not an integer in their range while parsing.
        [image] | width = inf | image.width | invalid type
        [image] | samples = 99999999999 | image.samples | invalid value
        [image] | max_depth = 1e30 | image.max_depth | invalid type
        [materials.red] | shininess = nan | materials.red.shininess | invalid type
        [materials.red] | shininess = -1 | materials.red.shininess | invalid value
    ";
    for row in cases
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("//"))
    {
        let cols: Vec<&str> = row.split(" | ").collect();
        let [section, assignment, field, says] = cols[..] else {
            panic!("a case is four columns: {row}")
        };
        let (key, value) = assignment.split_once(" = ").expect("key = value");
        let (text, line) = with(section, key, value);
        let e = parse(&text)
            .err()
            .unwrap_or_else(|| panic!("{key} = {value} was accepted"));
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(line), Some(field)),
            "{key} = {value}: {e}"
        );
        assert!(
            e.to_string().starts_with(&format!("t.toml:{line}: {field}: ")) && e.message.contains(says),
            "{key} = {value}: {e}"
        );
    }
}

/// TOML writes NaN and infinity six ways; all are refused.
#[test]
fn every_toml_spelling_of_nan_and_infinity_is_refused() {
    for v in ["nan", "+nan", "-nan", "inf", "+inf", "-inf"] {
        for (section, key, value) in [
            ("[materials.red]", "ior", v.to_owned()),
            ("[[sphere]]", "center", format!("[0, {v}, 0]")),
            ("[camera]", "fov", v.to_owned()),
            ("[camera]", "eye", format!("[{v}, 1, -5]")),
        ] {
            let (text, line) = with(section, key, &value);
            let e = parse(&text)
                .err()
                .unwrap_or_else(|| panic!("{key} = {value} was accepted"));
            assert_eq!(e.line, Some(line), "{e}");
            assert!(e.message.ends_with(&format!("got {v}")), "{e}");
        }
    }
}

#[test]
fn the_ends_of_every_range_are_accepted() {
    for (section, key, value) in [
        ("[image]", "width", "8192"),
        ("[image]", "samples", "16"),
        ("[image]", "adaptive", "1"),
        ("[image]", "max_depth", "0"),
        ("[image]", "max_depth", "16"),
        ("[image]", "background", "[1, 1, 1]"),
        ("[image]", "ambient", "[0, 0, 0]"),
        ("[camera]", "eye", "[-1e9, 1, -1e9]"),
        ("[camera]", "up", "[0, 1e-30, 0]"),
        ("[camera]", "fov", "1e-7"),
        ("[camera]", "fov", "179.9"),
        ("[materials.red]", "shininess", "1"),
        ("[materials.red]", "shininess", "10000"),
        ("[materials.red]", "ior", "0.25"),
        ("[materials.red]", "ior", "4"),
        ("[materials.red]", "transmit", "1"),
        ("[materials.red]", "checker", "{ color = [1, 1, 1], size = 1e-9 }"),
        ("[[sphere]]", "radius", "1e9"),
        ("[[plane]]", "normal", "[0, 1e9, 0]"),
        ("[[light]]", "position", "[1e9, 1e9, -1e9]"),
        ("[[light]]", "color", "[16, 0, 16]"),
    ] {
        let (text, _) = with(section, key, value);
        if let Err(e) = parse(&text) {
            panic!("{key} = {value} refused: {e}");
        }
    }
}

#[test]
fn looking_straight_down_along_the_default_up_names_a_written_line() {
    let e = parse(&GOOD.replace("eye = [0, 1, -5]", "eye = [0, 9, 0]"))
        .err()
        .unwrap();
    assert_eq!((e.line, e.field.as_deref()), (Some(4), Some("camera.look_at")), "{e}");
    assert!(e.message.contains("set camera.up"), "{e}");
}

#[test]
fn a_number_on_a_later_line_of_an_array_is_found_there() {
    let text = FULL.replace("center = [0, 1, 0]", "center = [\n  0,\n  1,\n  nan,\n]");
    let e = parse(&text).err().unwrap();
    let line = text.lines().position(|l| l.trim() == "nan,").unwrap() + 1;
    assert_eq!(
        (e.line, e.field.as_deref()),
        (Some(line), Some("sphere[0].center[2]")),
        "{e}"
    );
}

#[test]
fn a_vector_of_more_or_fewer_than_three_numbers_is_refused_at_its_line() {
    for (eye, found) in [("[0, 1, -5, 4]", 4), ("[0, 1]", 2), ("[0, 1, -5, 2, 3]", 5)] {
        let bad = GOOD.replace("eye = [0, 1, -5]", &format!("eye = {eye}"));
        let e = parse(&bad).err().unwrap();
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(3), Some("camera.eye")),
            "{eye}: {e}"
        );
        assert!(
            e.message.contains(&format!("invalid length {found}, expected 3")),
            "{eye}: {e}"
        );
    }
}

#[test]
fn too_many_spheres_says_how_many_and_the_limit() {
    let extra = "\n[[sphere]]\ncenter = [0, 1, 0]\nradius = 1\nmaterial = \"red\"\n".repeat(40);
    let text = GOOD.to_owned() + &extra;
    let s = parse(&text).unwrap();
    let e = s.world(NumberFormat::F32).unwrap_err().to_string();
    let most = protocol::MAX_SPHERES;
    // Named at the first sphere the wire cannot hold.
    let at = text.match_indices("center").nth(most).unwrap().0;
    let line = text[..at].matches('\n').count() + 1;
    assert_eq!(
        e,
        format!("t.toml:{line}: sphere[{most}]: 41 spheres, but the wire format holds {most} at most")
    );
}

#[test]
fn a_scene_no_format_can_render_names_what_is_seen_from_where() {
    let s = parse(&GOOD.replace("eye = [0, 1, -5]", "eye = [0, 1, -1e9]")).unwrap();
    let e = s
        .number_format(None, crate::fit::DEFAULT_TARGET, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no number format can render this scene"), "{e}");
    assert!(e.contains("sphere[0] at line 10 from camera.eye at line 3"), "{e}");
}
