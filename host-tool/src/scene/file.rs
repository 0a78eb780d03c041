//! The TOML file format, and reading it with errors that name the line.

use super::{Scene, SceneError};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::ops::Range;
use std::path::Path;
use toml::Spanned;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    #[serde(default)]
    pub image: Image,
    pub camera: CameraSpec,
    #[serde(default)]
    pub materials: BTreeMap<String, MaterialSpec>,
    #[serde(default)]
    pub sphere: Vec<SphereSpec>,
    #[serde(default)]
    pub plane: Vec<PlaneSpec>,
    #[serde(default)]
    pub light: Vec<LightSpec>,
    #[serde(default)]
    pub sun: Vec<SunSpec>,
}

/// Three numbers as the file gives them: each remembers where it was
/// written, so that an error can name the line and the component.
#[derive(Debug, Clone)]
pub struct Vec3<T> {
    /// The whole array's place in the file.
    pub span: Range<usize>,
    pub parts: [Spanned<T>; 3],
}

impl<T: Copy> Vec3<T> {
    /// Numbers the file did not write (defaults, or computed).
    pub fn new(v: [T; 3]) -> Self {
        Vec3 {
            span: 0..0,
            parts: v.map(|c| Spanned::new(0..0, c)),
        }
    }

    pub fn get(&self) -> [T; 3] {
        self.parts.each_ref().map(|c| *c.get_ref())
    }

    /// The same places, other values.
    pub(super) fn map(&self, f: impl Fn(T) -> T) -> Self {
        Vec3 {
            span: self.span.clone(),
            parts: self.parts.each_ref().map(|c| Spanned::new(c.span(), f(*c.get_ref()))),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Vec3<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        // A Vec first: serde's arrays take the first three of a longer list
        // and drop the rest unread.
        let whole = Spanned::<Vec<Spanned<T>>>::deserialize(d)?;
        let span = whole.span();
        let parts: [Spanned<T>; 3] = whole
            .into_inner()
            .try_into()
            .map_err(|v: Vec<_>| serde::de::Error::invalid_length(v.len(), &"3 numbers"))?;
        Ok(Vec3 { span, parts })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Image {
    /// Signed and wide, so that -1 or 100000 meets the range check (which
    /// names it) rather than the type's.
    pub width: Spanned<i32>,
    pub height: Spanned<i32>,
    pub samples: Spanned<u8>,
    /// Supersample only where the grid's corners differ by more than this.
    pub adaptive: Spanned<f32>,
    pub max_depth: Spanned<u8>,
    pub background: Vec3<f32>,
    pub ambient: Vec3<f32>,
}

impl Default for Image {
    fn default() -> Self {
        Image {
            width: Spanned::new(0..0, 320),
            height: Spanned::new(0..0, 240),
            samples: Spanned::new(0..0, 1),
            adaptive: Spanned::new(0..0, 0.0),
            max_depth: Spanned::new(0..0, protocol::DEFAULT_MAX_DEPTH),
            background: Vec3::new([0.0, 0.0, 0.0]),
            ambient: Vec3::new([0.1, 0.1, 0.1]),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub eye: Vec3<f64>,
    pub look_at: Vec3<f64>,
    #[serde(default = "default_up")]
    pub up: Vec3<f64>,
    /// Vertical field of view, degrees.
    #[serde(default = "default_fov")]
    pub fov: Spanned<f64>,
}

fn default_up() -> Vec3<f64> {
    Vec3::new([0.0, 1.0, 0.0])
}
fn default_fov() -> Spanned<f64> {
    Spanned::new(0..0, 45.0)
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialSpec {
    pub color: Vec3<f32>,
    pub diffuse: Spanned<f32>,
    pub specular: Spanned<f32>,
    pub shininess: Spanned<u16>,
    pub reflect: Spanned<f32>,
    pub transmit: Spanned<f32>,
    pub ior: Spanned<f32>,
    pub checker: Option<CheckerSpec>,
}

impl Default for MaterialSpec {
    fn default() -> Self {
        let n = |v| Spanned::new(0..0, v);
        MaterialSpec {
            color: Vec3::new([1.0; 3]),
            diffuse: n(0.8),
            specular: n(0.0),
            shininess: Spanned::new(0..0, 32),
            reflect: n(0.0),
            transmit: n(0.0),
            ior: n(1.5),
            checker: None,
        }
    }
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct CheckerSpec {
    pub color: Vec3<f32>,
    pub size: Spanned<f32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    pub center: Vec3<f32>,
    pub radius: Spanned<f32>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub point: Vec3<f32>,
    pub normal: Vec3<f32>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    pub position: Vec3<f32>,
    #[serde(default = "white")]
    pub color: Vec3<f32>,
}

/// A light so far away that only its direction counts: the sun.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SunSpec {
    /// Towards the light, from the scene; any length.
    pub direction: Vec3<f32>,
    #[serde(default = "white")]
    pub color: Vec3<f32>,
}

fn white() -> Vec3<f32> {
    Vec3::new([1.0; 3])
}

/// The first control character TOML forbids (all but tab and line ends),
/// which toml's parser reports only as an unexpected token: its line, and
/// a message naming it and its column.
fn control_character(text: &str) -> Option<(usize, String)> {
    let (at, c) = text
        .char_indices()
        .find(|&(_, c)| c.is_control() && !matches!(c, '\t' | '\n' | '\r'))?;
    let (line, column) = line_and_column(text, at);
    Some((
        line,
        format!(
            "column {column}: control character U+{:04X}; a scene file is text",
            c as u32
        ),
    ))
}

/// The line and column, from 1, of byte `at` of `text`.
fn line_and_column(text: &str, at: usize) -> (usize, usize) {
    let before = &text[..at];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (
        before.matches('\n').count() + 1,
        before[line_start..].chars().count() + 1,
    )
}

/// toml says only "duplicate key": this names the key, or the table, and
/// the line it was first given on.
fn duplicate(text: &str, span: Range<usize>) -> String {
    let Some(key) = text.get(span.clone()) else {
        return "duplicate key".to_owned();
    };
    // Split once: a file of a million lines is searched, not re-split a line at a time.
    let lines: Vec<&str> = text.split('\n').collect();
    let here = text[..span.start].matches('\n').count();
    let line_start = text[..span.start].rfind('\n').map_or(0, |i| i + 1);
    let start = bare(&text[line_start..span.start]);
    // A dotted key (`eye.x = 1`) as written, where toml's span has only `x`;
    // one in an inline table (`eye = { x = 1, x = 2 }`) under the table's.
    let written = format!("{start}{key}");
    let inline = start
        .rfind('{')
        .map(|at| start[..at].trim_end().trim_end_matches('=').trim());
    let key = match inline {
        _ if written.chars().all(|c| c.is_alphanumeric() || "_-.".contains(c)) => written,
        Some(table) if !table.is_empty() => format!("{table}.{key}"),
        _ => key.to_owned(),
    };
    let key = key.as_str();
    let line = |i: usize| lines.get(i).copied().unwrap_or("").trim_end_matches('\r');
    let first_of = |from: usize, pred: &dyn Fn(&str) -> bool| (from..here).find(|&i| pred(line(i))).map(|i| i + 1);
    let (what, first) = if start.starts_with('[') {
        let table = header(line(here)).unwrap_or(key);
        (format!("table [{table}]"), first_of(0, &|l| header(l) == Some(table)))
    } else {
        // The key's table: the last header before it.
        let section = (0..here).rev().find(|&i| bare(line(i)).starts_with('['));
        let name = section.map_or(key.to_owned(), |i| {
            format!(
                "{}.{key}",
                bare(line(i))
                    .trim_start_matches('[')
                    .split(']')
                    .next()
                    .unwrap_or("")
                    .trim()
            )
        });
        let is_key = |l: &str| {
            bare(l)
                .strip_prefix(key)
                .is_some_and(|r| r.trim_start().starts_with('='))
        };
        (format!("key {name}"), first_of(section.map_or(0, |i| i + 1), &is_key))
    };
    match first {
        Some(line) => format!("{what} is given twice (first at line {line})"),
        None => format!("{what} is given twice"),
    }
}

/// A line without its indent, or the byte-order mark a file may start with.
fn bare(line: &str) -> &str {
    line.trim_start_matches('\u{feff}').trim_start()
}

/// The table a header line opens: `[name]`, not an array's `[[name]]`.
fn header(line: &str) -> Option<&str> {
    let rest = bare(line).strip_prefix('[')?;
    (!rest.starts_with('[')).then(|| rest.split(']').next().unwrap_or("").trim())
}

fn line_of(text: &str, span: &Range<usize>) -> Option<usize> {
    (span.end > 0).then(|| text[..span.start.min(text.len())].matches('\n').count() + 1)
}

impl Scene {
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let failed = |line, message| SceneError {
            file: path.to_owned(),
            line,
            field: None,
            message,
        };
        let bytes = std::fs::read(path).map_err(|e| failed(None, format!("cannot read: {e}")))?;
        let text = String::from_utf8(bytes).map_err(|e| {
            let good = &e.as_bytes()[..e.utf8_error().valid_up_to()];
            let (line, column) = line_and_column(&String::from_utf8_lossy(good), good.len());
            failed(Some(line), format!("column {column}: not UTF-8 text"))
        })?;
        Self::parse(path, text)
    }

    pub fn parse(path: &Path, text: String) -> Result<Scene, SceneError> {
        if let Some((line, message)) = control_character(&text) {
            return Err(SceneError {
                file: path.to_owned(),
                line: Some(line),
                field: None,
                message,
            });
        }
        let de = toml::Deserializer::parse(&text).map_err(|e| {
            let span = e.span();
            let message = match &span {
                Some(s) if e.message() == "duplicate key" => duplicate(&text, s.clone()),
                _ => e.message().to_owned(),
            };
            SceneError {
                file: path.to_owned(),
                line: span.and_then(|s| line_of(&text, &s)),
                field: None,
                message,
            }
        })?;
        let file: SceneFile = serde_path_to_error::deserialize(de).map_err(|e| {
            // Spanned<T> adds a private segment to the path; users never wrote it.
            let field = e.path().to_string().replace(".$__serde_spanned_private_value", "");
            let inner = e.into_inner();
            SceneError {
                file: path.to_owned(),
                line: inner.span().and_then(|s| line_of(&text, &s)),
                field: (field != ".").then_some(field),
                message: inner.message().to_owned(),
            }
        })?;
        let scene = Scene {
            path: path.to_owned(),
            file,
            text,
        };
        scene.validate()?;
        Ok(scene)
    }

    /// The line `span` starts on, if the file wrote it.
    pub(super) fn line(&self, span: &Range<usize>) -> Option<usize> {
        line_of(&self.text, span)
    }

    pub(super) fn err(&self, span: &Range<usize>, field: String, message: String) -> SceneError {
        SceneError {
            file: self.path.clone(),
            line: line_of(&self.text, span),
            field: Some(field),
            message,
        }
    }
}
