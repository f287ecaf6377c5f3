//! The mesh type and its validation.

use std::path::PathBuf;

/// Errors from building, reading or writing meshes. Messages name the file and what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// The mesh breaks an invariant of [`Mesh`].
    #[error("invalid mesh{}: {reason}", file_suffix(.file))]
    Invalid {
        /// The file the mesh came from, when it came from one.
        file: Option<PathBuf>,
        /// What is wrong.
        reason: String,
    },
    /// The file could not be parsed in its format.
    #[error("cannot read mesh '{}': {reason}", .file.display())]
    Parse {
        /// The file.
        file: PathBuf,
        /// What the parser said.
        reason: String,
    },
    /// The file extension names no supported format.
    #[error("mesh file '{}' has an unsupported extension (expected one of: {expected})", .file.display())]
    UnsupportedFormat {
        /// The file.
        file: PathBuf,
        /// The extensions that work here.
        expected: &'static str,
    },
    /// An operating-system I/O error.
    #[error("I/O error on '{}': {cause}", .file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The underlying error.
        cause: std::io::Error,
    },
}

fn file_suffix(file: &Option<PathBuf>) -> String {
    file.as_ref()
        .map(|f| format!(" in '{}'", f.display()))
        .unwrap_or_default()
}

/// A triangle mesh: vertices in metres (the frame is the caller's), counter-clockwise triangles
/// seen from outside.
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions, [V, 3], metres.
    pub vertices: Vec<[f32; 3]>,
    /// Triangles as vertex indices, [F, 3].
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Builds a mesh, refusing one that is empty, has non-finite coordinates or indices out of range.
    pub fn new(vertices: Vec<[f32; 3]>, triangles: Vec<[u32; 3]>) -> Result<Self, GeometryError> {
        let mesh = Mesh { vertices, triangles };
        mesh.validate()
            .map_err(|reason| GeometryError::Invalid { file: None, reason })?;
        Ok(mesh)
    }

    /// Checks the invariants, returning what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if self.vertices.is_empty() || self.triangles.is_empty() {
            return Err(format!(
                "mesh is empty ({} vertices, {} triangles)",
                self.vertices.len(),
                self.triangles.len()
            ));
        }
        if let Some(i) = self.vertices.iter().position(|v| v.iter().any(|c| !c.is_finite())) {
            return Err(format!(
                "vertex {i} has a NaN or infinite coordinate: {:?}",
                self.vertices[i]
            ));
        }
        let n = self.vertices.len() as u32;
        if let Some(i) = self.triangles.iter().position(|t| t.iter().any(|&k| k >= n)) {
            return Err(format!(
                "triangle {i} {:?} refers to a vertex out of range (the mesh has {n} vertices)",
                self.triangles[i]
            ));
        }
        Ok(())
    }

    /// Axis-aligned bounds (min, max), metres.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        point_bounds(&self.vertices)
    }

    /// Extent of the bounding box along each axis, metres.
    pub fn extent(&self) -> [f32; 3] {
        let (lo, hi) = self.bounds();
        [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]]
    }

    /// Diagonal of the bounding box, metres: the object scale the networks take as their
    /// fourth input channel (docs/method.md "Networks").
    pub fn bounding_box_diagonal(&self) -> f32 {
        self.extent().iter().map(|e| e * e).sum::<f32>().sqrt()
    }

    /// Enclosed volume by the divergence theorem, m³ (meaningful for closed, outward-oriented meshes).
    pub fn signed_volume(&self) -> f64 {
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| self.vertices[i as usize].map(f64::from));
                let cross = [
                    b[1] * c[2] - b[2] * c[1],
                    b[2] * c[0] - b[0] * c[2],
                    b[0] * c[1] - b[1] * c[0],
                ];
                (a[0] * cross[0] + a[1] * cross[1] + a[2] * cross[2]) / 6.0
            })
            .sum()
    }
}

/// Axis-aligned bounding box (min, max corners) of `points`, metres; infinite for none.
pub fn point_bounds(points: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for v in points {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_cube() -> Mesh {
        crate::io::tests::cube_mesh()
    }

    #[test]
    fn refuses_empty_nan_and_out_of_range() {
        assert!(Mesh::new(vec![], vec![]).is_err());
        let e = Mesh::new(vec![[0.0, f32::NAN, 0.0]; 3], vec![[0, 1, 2]]).unwrap_err();
        assert!(e.to_string().contains("NaN"), "{e}");
        let e = Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 3]]).unwrap_err();
        assert!(e.to_string().contains("out of range"), "{e}");
    }

    #[test]
    fn cube_volume_is_one() {
        assert!((unit_cube().signed_volume() - 1.0).abs() < 1e-9);
    }
}
