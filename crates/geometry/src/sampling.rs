//! Area-weighted surface sampling.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::Mesh;

/// Points on a mesh's surface, [N, 3] metres, with the triangle each lies on.
pub struct SurfaceSample {
    /// Sampled points.
    pub points: Vec<[f32; 3]>,
    /// Triangle index of each point.
    pub triangles: Vec<u32>,
}

/// Samples `n` points uniformly by area (a triangle by its area, then uniform barycentric
/// coordinates by the square-root trick), reproducibly from `seed`.
pub fn sample_surface(mesh: &Mesh, n: usize, seed: u64) -> SurfaceSample {
    let areas: Vec<f64> = crate::normals::face_area_normals(mesh)
        .iter()
        .map(|a| 0.5 * ((a[0] as f64).powi(2) + (a[1] as f64).powi(2) + (a[2] as f64).powi(2)).sqrt())
        .collect();
    let mut cumulative = Vec::with_capacity(areas.len());
    let mut total = 0.0;
    for a in &areas {
        total += a;
        cumulative.push(total);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(n);
    let mut triangles = Vec::with_capacity(n);
    for _ in 0..n {
        let u: f64 = rng.random::<f64>() * total;
        let t = cumulative.partition_point(|&c| c < u).min(areas.len() - 1);
        let (r1, r2): (f64, f64) = (rng.random(), rng.random());
        let s = r1.sqrt();
        let (wa, wb, wc) = (1.0 - s, s * (1.0 - r2), s * r2);
        let [a, b, c] = mesh.triangles[t].map(|i| mesh.vertices[i as usize]);
        points.push([0, 1, 2].map(|k| (wa * a[k] as f64 + wb * b[k] as f64 + wc * c[k] as f64) as f32));
        triangles.push(t as u32);
    }
    SurfaceSample { points, triangles }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_lie_on_their_triangles_and_follow_area() {
        // Two triangles in z = 0 of areas 0.5 and 1.5.
        let m = Mesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [3.0, 0.0, 0.0],
                [0.0, 3.0, 0.0],
                [3.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [3, 5, 4]],
        )
        .unwrap();
        let n = 20000;
        let s = sample_surface(&m, n, 7);
        assert!(s.points.iter().all(|p| p[2] == 0.0));
        for (p, &t) in s.points.iter().zip(&s.triangles) {
            if t == 0 {
                assert!(p[0] >= -1e-6 && p[1] >= -1e-6 && p[0] + p[1] <= 1.0 + 1e-6);
            }
        }
        let first = s.triangles.iter().filter(|&&t| t == 0).count() as f64 / n as f64;
        // Expected 0.25; the binomial standard deviation is 0.003.
        assert!((first - 0.25).abs() < 0.012, "{first}");
        // Uniform within a triangle: mean of the unit triangle's samples is its centroid (1/3, 1/3).
        let pts: Vec<_> = s
            .points
            .iter()
            .zip(&s.triangles)
            .filter(|(_, &t)| t == 0)
            .map(|(p, _)| p)
            .collect();
        let mx = pts.iter().map(|p| p[0] as f64).sum::<f64>() / pts.len() as f64;
        assert!((mx - 1.0 / 3.0).abs() < 0.01, "{mx}");
        // Seeded.
        assert_eq!(sample_surface(&m, 10, 3).points, sample_surface(&m, 10, 3).points);
        assert_ne!(sample_surface(&m, 10, 3).points, sample_surface(&m, 10, 4).points);
    }
}
