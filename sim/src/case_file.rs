//! Test-case files in the two shipped formats (ARCHITECTURE §4).
//!
//! - VPG (`data/vpg/test-cases`): `mesh R G B x y z α β γ`, colour in [0, 1].
//! - GTI (`data/gti/preset`): `label mesh x y z α β γ`; `#` lines and blank lines are skipped;
//!   the one object whose label is not `block` is the target.
//!
//! Poses are of each shape's own frame with R = Rx(α)·Ry(β)·Rz(γ); see [`crate::mesh`] for
//! the per-mesh frame fix. Lines whose object lies outside the workspace (parked beside the table
//! or below it) are not part of the scene; they are reported in [`CaseFile::skipped_lines`].

use std::path::Path;

use opg_common::config::WorkspaceConfig;
use opg_common::files::{read_bounded, BoundedReadError};

use crate::error::SimError;
use crate::mesh::{MeshId, MeshLibrary};
use crate::scene::{palette, ObjectSpec, Pose};

/// Which of the two line formats a file uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum CaseFormat {
    /// `mesh R G B x y z α β γ`
    Vpg,
    /// `label mesh x y z α β γ`
    Gti,
}

/// A parsed case file.
#[derive(Debug, Clone)]
pub struct CaseFile {
    /// The format the lines were in.
    pub format: CaseFormat,
    /// The objects inside the workspace, in file order.
    pub objects: Vec<ObjectSpec>,
    /// 1-based line of each object in `objects`.
    pub object_lines: Vec<usize>,
    /// 1-based lines whose object lies outside the workspace.
    pub skipped_lines: Vec<usize>,
    /// Index into `objects` of the file's own target (GTI files), if any.
    pub target: Option<usize>,
}

/// Longest case file accepted, bytes: far more than any real scene, and bounded.
const MAX_CASE_BYTES: u64 = 1 << 20;

/// Reads and parses a case file.
pub fn load_case(path: &Path, workspace: &WorkspaceConfig) -> Result<CaseFile, SimError> {
    let shown = path.display().to_string();
    let whole_file = |message: String| SimError::Case {
        path: shown.clone(),
        line: 0,
        field: "file".into(),
        message,
    };
    let bytes = match read_bounded(path, MAX_CASE_BYTES) {
        Ok(bytes) => bytes,
        Err(BoundedReadError::Io(source)) => {
            return Err(SimError::Io {
                path: shown,
                source,
            })
        }
        Err(e @ BoundedReadError::TooLarge { .. }) => return Err(whole_file(e.to_string())),
    };
    let text = String::from_utf8(bytes).map_err(|e| whole_file(format!("not UTF-8 text: {e}")))?;
    parse_case(&shown, &text, workspace)
}

/// Parses the text of a case file; `path` names it in errors.
pub fn parse_case(
    path: &str,
    text: &str,
    workspace: &WorkspaceConfig,
) -> Result<CaseFile, SimError> {
    let lib = MeshLibrary::get();
    let err = |line: usize, field: &str, message: String| SimError::Case {
        path: path.to_string(),
        line,
        field: field.to_string(),
        message,
    };
    let mut format: Option<CaseFormat> = None;
    let mut out = CaseFile {
        format: CaseFormat::Vpg,
        objects: vec![],
        object_lines: vec![],
        skipped_lines: vec![],
        target: None,
    };
    let mut target_lines = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let content = raw.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let tokens: Vec<&str> = content.split_whitespace().collect();
        let this_format = match tokens.len() {
            10 => CaseFormat::Vpg,
            8 => CaseFormat::Gti,
            n => {
                return Err(err(line, "line", format!(
                    "has {n} fields; expected 10 (`mesh R G B x y z α β γ`) or 8 (`label mesh x y z α β γ`)"
                )))
            }
        };
        match format {
            None => format = Some(this_format),
            Some(f) if f != this_format => {
                return Err(err(
                    line,
                    "line",
                    format!("is in {this_format:?} format but earlier lines are {f:?}"),
                ))
            }
            _ => {}
        }
        let ObjectLine {
            mesh,
            color,
            label,
            pose: v,
        } = parse_object(&tokens, this_format, &|field: &str, message: String| {
            err(line, field, message)
        })?;
        let inside = (workspace.x[0]..=workspace.x[1]).contains(&v[0])
            && (workspace.y[0]..=workspace.y[1]).contains(&v[1])
            && v[2] > workspace.z[0] - 0.01
            && v[2] < workspace.z[1];
        if !inside {
            out.skipped_lines.push(line);
            continue;
        }
        let pose = Pose::from_case(
            [v[0], v[1], v[2]],
            [v[3], v[4], v[5]],
            lib.mesh(mesh).case_frame,
        );
        if label.as_deref().is_some_and(|l| l != "block") {
            target_lines.push(line);
            out.target = Some(out.objects.len());
        }
        out.objects.push(ObjectSpec {
            mesh,
            color,
            label,
            pose,
        });
        out.object_lines.push(line);
    }
    out.format = format.ok_or_else(|| err(0, "file", "has no object lines".into()))?;
    if target_lines.len() > 1 {
        return Err(err(
            target_lines[1],
            "label",
            format!(
            "a second target (the first is on line {}); a GTI preset names one non-`block` object",
            target_lines[0]
        ),
        ));
    }
    if out.objects.is_empty() {
        return Err(err(0, "file", "no object lies inside the workspace".into()));
    }
    Ok(out)
}

/// One object line's fields.
struct ObjectLine {
    mesh: MeshId,
    color: [u8; 3],
    label: Option<String>,
    /// x, y, z, α, β, γ.
    pose: [f32; 6],
}

/// One object line's fields, in `format`. `err` makes the error for a field of this line.
fn parse_object(
    tokens: &[&str],
    format: CaseFormat,
    err: &dyn Fn(&str, String) -> SimError,
) -> Result<ObjectLine, SimError> {
    let lib = MeshLibrary::get();
    let number = |k: usize, field: &str| -> Result<f32, SimError> {
        let v: f32 = tokens[k]
            .parse()
            .map_err(|_| err(field, format!("`{}` is not a number", tokens[k])))?;
        if !v.is_finite() {
            return Err(err(field, format!("`{}` is not finite", tokens[k])));
        }
        Ok(v)
    };
    let mesh_at = |k: usize| -> Result<MeshId, SimError> {
        lib.find(tokens[k]).ok_or_else(|| {
            err(
                "mesh",
                format!(
                    "`{}` is not a block mesh (one of {})",
                    tokens[k],
                    lib.names().join(", ")
                ),
            )
        })
    };
    let (mesh, color, label, first_pose) = match format {
        CaseFormat::Vpg => {
            let mesh = mesh_at(0)?;
            let mut rgb = [0u8; 3];
            for (c, field) in ["r", "g", "b"].iter().enumerate() {
                let v = number(1 + c, field)?;
                if !(0.0..=1.0).contains(&v) {
                    return Err(err(field, format!("{v} is outside [0, 1]")));
                }
                rgb[c] = (v * 255.0).round() as u8;
            }
            (mesh, rgb, None, 4)
        }
        CaseFormat::Gti => {
            let label = tokens[0];
            let color = palette::gti_label_color(label).ok_or_else(|| {
                err(
                    "label",
                    format!("`{label}` is not one of {}", palette::GTI_LABELS.join(", ")),
                )
            })?;
            (mesh_at(1)?, color, Some(label.to_string()), 2)
        }
    };
    let names = ["x", "y", "z", "alpha", "beta", "gamma"];
    let mut v = [0f32; 6];
    for (k, name) in names.iter().enumerate() {
        v[k] = number(first_pose + k, name)?;
    }
    Ok(ObjectLine {
        mesh,
        color,
        label,
        pose: v,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ws() -> WorkspaceConfig {
        WorkspaceConfig::default()
    }

    #[test]
    fn vpg_line_parses_and_parked_objects_are_skipped() {
        let text = "4.obj 0.5 0.25 1.0 -0.5 0.0 0.025 0 0 0\n7.obj 1 1 1 -0.9 0.2 0.01 0 0 0\n6.obj 1 1 1 -0.6 0.1 -726.5 0 0 0\n";
        let case = parse_case("t.txt", text, &ws()).unwrap();
        assert_eq!(case.format, CaseFormat::Vpg);
        assert_eq!(case.objects.len(), 1);
        assert_eq!(case.skipped_lines, vec![2, 3]);
        assert_eq!(case.objects[0].color, [128, 64, 255]);
        assert_eq!(case.target, None);
    }

    #[test]
    fn gti_target_is_the_non_block_object() {
        let text = "# comment\n\nblock 4.obj -0.5 0 0.025 0 0 0\nred 8.obj -0.55 0 0.025 0 0 0\n";
        let case = parse_case("g.txt", text, &ws()).unwrap();
        assert_eq!(case.format, CaseFormat::Gti);
        assert_eq!(case.target, Some(1));
        assert_eq!(case.object_lines, vec![3, 4]);
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let cases = [
            ("4.obj 0.5 0.25 1.0 -0.5 zero 0.025 0 0 0\n", 1, "y"),
            (
                "block 4.obj -0.5 0 0.025 0 0 0\nblock 9.obj -0.5 0 0.025 0 0 0\n",
                2,
                "mesh",
            ),
            ("purple 4.obj -0.5 0 0.025 0 0 0\n", 1, "label"),
            ("4.obj 1.5 0 0 -0.5 0 0.025 0 0 0\n", 1, "r"),
            ("4.obj -0.5 0 0.025\n", 1, "line"),
            (
                "4.obj 1 1 1 -0.5 0 0.025 0 0 0\nblock 4.obj -0.5 0 0.025 0 0 0\n",
                2,
                "line",
            ),
            ("4.obj 1 1 1 -0.5 0 0.025 NaN 0 0\n", 1, "alpha"),
        ];
        for (text, line, field) in cases {
            match parse_case("bad.txt", text, &ws()).unwrap_err() {
                SimError::Case {
                    path,
                    line: l,
                    field: f,
                    ..
                } => {
                    assert_eq!(
                        (path.as_str(), l, f.as_str()),
                        ("bad.txt", line, field),
                        "{text}"
                    );
                }
                other => panic!("{other:?}"),
            }
        }
        assert!(parse_case("empty.txt", "# nothing\n", &ws()).is_err());
    }
}
