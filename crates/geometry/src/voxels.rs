//! Voxelisation on a regular grid: the solid (voxel centres inside the mesh) and the surface
//! (voxels the surface passes through).

use crate::query::MeshQuery;
use crate::Mesh;

/// Occupied voxels of a regular grid; each voxel is reported by its centre, metres.
#[derive(Debug, Clone)]
pub struct Voxels {
    /// Edge length of a voxel, metres.
    pub pitch: f32,
    /// Centres of the occupied voxels, metres.
    pub centres: Vec<[f32; 3]>,
}

impl Voxels {
    /// Volume of the occupied voxels, m³.
    pub fn volume(&self) -> f64 {
        self.centres.len() as f64 * (self.pitch as f64).powi(3)
    }
}

/// Grid over the mesh's bounds: voxel (i, j, k) has centre lo + (i + ½)·pitch.
fn grid(mesh: &Mesh, pitch: f32) -> ([f32; 3], [usize; 3]) {
    let (lo, hi) = mesh.bounds();
    let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / pitch).ceil() as usize).max(1));
    (lo, dims)
}

/// Voxels whose centre is inside the mesh (the filled object).
pub fn solid(query: &MeshQuery, pitch: f32) -> Voxels {
    let (lo, dims) = grid(query.mesh(), pitch);
    let mut centres = Vec::new();
    for i in 0..dims[0] {
        for j in 0..dims[1] {
            for k in 0..dims[2] {
                let c = [i, j, k].map(|n| n as f32 + 0.5);
                let p = [lo[0] + c[0] * pitch, lo[1] + c[1] * pitch, lo[2] + c[2] * pitch];
                if query.is_inside(p) {
                    centres.push(p);
                }
            }
        }
    }
    Voxels { pitch, centres }
}

/// Where the voxel grid of [`surface`] lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SurfaceGrid {
    /// Voxel (i, j, k) spans lo + [i, i + 1)·pitch from the mesh's bounding-box corner lo: the
    /// count does not change when the mesh moves.
    #[default]
    BoundingBox,
    /// The reference's grid (trimesh's `voxelized`): voxel centres at integer multiples of the
    /// pitch from the origin, a point belonging to the nearest centre. The count changes with
    /// where the mesh lies (by 20–30 % on thin objects), but matches the paper's numbers.
    Origin,
}

/// Voxels the surface passes through, found by subdividing every triangle at its edges'
/// midpoints until no edge is longer than pitch / 2 and marking the voxels of the resulting
/// vertices — what the reference's voxeliser (trimesh's subdivide-then-round) does, on either
/// grid.
pub fn surface(mesh: &Mesh, pitch: f32, grid_kind: SurfaceGrid) -> Voxels {
    let (lo, dims) = grid(mesh, pitch);
    let mut occupied = std::collections::BTreeSet::new();
    let index = |p: [f32; 3]| -> [i64; 3] {
        match grid_kind {
            SurfaceGrid::BoundingBox => {
                [0, 1, 2].map(|k| (((p[k] - lo[k]) / pitch).floor().max(0.0) as i64).min(dims[k] as i64 - 1))
            }
            SurfaceGrid::Origin => [0, 1, 2].map(|k| (p[k] / pitch).round() as i64),
        }
    };
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        let len =
            |p: [f32; 3], q: [f32; 3]| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        let longest = len(a, b).max(len(b, c)).max(len(c, a));
        // k rounds of midpoint subdivision put the vertices on the lattice of spacing 1 / 2^k in
        // barycentric coordinates; trimesh stops after 10 rounds.
        let mut n = 1usize;
        while longest / n as f32 > 0.5 * pitch && n < 1024 {
            n *= 2;
        }
        for i in 0..=n {
            for j in 0..=(n - i) {
                let (u, v) = (i as f32 / n as f32, j as f32 / n as f32);
                let w = 1.0 - u - v;
                occupied.insert(index([0, 1, 2].map(|k| w * a[k] + u * b[k] + v * c[k])));
            }
        }
    }
    let centres = occupied
        .into_iter()
        .map(|ix| match grid_kind {
            SurfaceGrid::BoundingBox => [0, 1, 2].map(|k| lo[k] + (ix[k] as f32 + 0.5) * pitch),
            SurfaceGrid::Origin => [0, 1, 2].map(|k| ix[k] as f32 * pitch),
        })
        .collect();
    Voxels { pitch, centres }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scaled_cube(s: f32, offset: f32) -> Mesh {
        let mut m = crate::io::tests::cube_mesh();
        for v in &mut m.vertices {
            for c in v.iter_mut() {
                *c = *c * s + offset;
            }
        }
        m
    }

    #[test]
    fn solid_volume_of_a_box_is_exact_when_the_pitch_divides_it() {
        let cube = scaled_cube(0.04, 0.0);
        let v = solid(&MeshQuery::new(&cube).unwrap(), 0.005);
        assert_eq!(v.centres.len(), 8 * 8 * 8);
        assert!((v.volume() / 0.04f64.powi(3) - 1.0).abs() < 1e-5);
    }

    #[test]
    fn surface_voxels_cover_the_shell_only() {
        let cube = scaled_cube(0.04, 0.0);
        let s = surface(&cube, 0.005, SurfaceGrid::BoundingBox);
        // The 8×8×8 grid's outer shell: 8³ − 6³ voxels.
        assert_eq!(s.centres.len(), 8 * 8 * 8 - 6 * 6 * 6);
    }

    #[test]
    fn the_origin_grid_rounds_to_multiples_of_the_pitch() {
        // A 4 cm cube from 1.2 mm: its faces x = 1.2 mm and x = 41.2 mm round to the centres
        // 0 and 40 mm, so the shell spans centres 0..=40 mm, 9 per axis: 9³ − 7³ voxels, all
        // on multiples of 5 mm. The bounding-box grid gives 8³ − 6³ wherever the cube is.
        let cube = scaled_cube(0.04, 0.0012);
        let s = surface(&cube, 0.005, SurfaceGrid::Origin);
        assert_eq!(s.centres.len(), 9 * 9 * 9 - 7 * 7 * 7);
        for c in &s.centres {
            for x in c {
                let r = x / 0.005;
                assert!((r - r.round()).abs() < 1e-4, "{c:?}");
            }
        }
        assert_eq!(
            surface(&cube, 0.005, SurfaceGrid::BoundingBox).centres.len(),
            8 * 8 * 8 - 6 * 6 * 6
        );
    }
}
