//! Units: meshes are metres in grasptta; a mesh that looks like millimetres or centimetres is
//! refused unless the user gives a scale.

use std::path::Path;

use crate::{GeometryError, Mesh};

/// Largest extent above which a mesh is taken for millimetres or centimetres, metres.
pub const MAX_EXTENT_M: f32 = 2.0;
/// Largest extent below which a mesh is taken for another unit, metres.
pub const MIN_EXTENT_M: f32 = 0.005;

/// Scales `mesh` by `scale` (if given), then checks that its largest extent is plausible for a
/// hand-held object in metres (5 mm to 2 m). Without a scale, an implausible size is an error
/// that names the file and the `--scale` that would fix it.
pub fn check_metres(mesh: &mut Mesh, file: &Path, scale: Option<f32>) -> Result<(), GeometryError> {
    if let Some(s) = scale {
        if !(s.is_finite() && s > 0.0) {
            return Err(GeometryError::Invalid {
                file: Some(file.to_path_buf()),
                reason: format!("--scale must be a positive number, got {s}"),
            });
        }
        for v in &mut mesh.vertices {
            for c in v.iter_mut() {
                *c *= s;
            }
        }
    }
    if let Some(v) = mesh.vertices.iter().find(|v| v.iter().any(|c| !c.is_finite())) {
        let after = scale.map(|s| format!(" after --scale {s}")).unwrap_or_default();
        return Err(GeometryError::Invalid {
            file: Some(file.to_path_buf()),
            reason: format!("a vertex is {v:?}{after}: every coordinate must be a finite number"),
        });
    }
    let largest = mesh.extent().into_iter().fold(0.0f32, f32::max);
    if (MIN_EXTENT_M..=MAX_EXTENT_M).contains(&largest) {
        return Ok(());
    }
    // Hand-held objects are 3–25 cm: in centimetres that is 3–25 units, in millimetres 30–250.
    let (unit, hint) = if largest >= 30.0 {
        ("millimetres", "0.001")
    } else if largest > MAX_EXTENT_M {
        ("centimetres", "0.01")
    } else {
        ("an unknown unit (too small for metres)", "the factor to metres")
    };
    let reason = match scale {
        Some(s) => format!("after --scale {s} it is {largest} m across, not 5 mm–2 m"),
        None => format!("{largest} units across: looks like {unit}; pass --scale {hint}"),
    };
    Err(GeometryError::Invalid {
        file: Some(file.to_path_buf()),
        reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn box_of(size: f32) -> Mesh {
        let mut m = crate::io::tests::cube_mesh();
        for v in &mut m.vertices {
            for c in v.iter_mut() {
                *c *= size;
            }
        }
        m
    }

    #[test]
    fn millimetres_and_centimetres_are_refused_with_the_scale_to_pass() {
        let f = Path::new("mug.obj");
        let e = check_metres(&mut box_of(120.0), f, None).unwrap_err().to_string();
        assert!(
            e.contains("mug.obj") && e.contains("millimetres") && e.contains("--scale 0.001"),
            "{e}"
        );
        let e = check_metres(&mut box_of(12.0), f, None).unwrap_err().to_string();
        assert!(e.contains("centimetres") && e.contains("--scale 0.01"), "{e}");
        assert!(check_metres(&mut box_of(0.001), f, None).is_err());
        assert!(check_metres(&mut box_of(0.12), f, None).is_ok());
        let mut m = box_of(120.0);
        check_metres(&mut m, f, Some(0.001)).unwrap();
        assert!((m.extent()[0] - 0.12).abs() < 1e-6);
        assert!(check_metres(&mut box_of(1.0), f, Some(-1.0)).is_err());
    }

    /// Finite coordinates that --scale overflows to inf, and NaN in the file, are refused.
    #[test]
    fn coordinates_must_stay_finite() {
        let f = Path::new("big.obj");
        let e = check_metres(&mut box_of(1e30), f, Some(1e10)).unwrap_err().to_string();
        assert!(e.contains("after --scale") && e.contains("finite"), "{e}");
        let mut m = box_of(0.1);
        m.vertices[3][1] = f32::NAN;
        let e = check_metres(&mut m, f, None).unwrap_err().to_string();
        assert!(e.contains("big.obj") && e.contains("NaN"), "{e}");
    }
}
