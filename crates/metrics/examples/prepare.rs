//! Times the preparation of objects for the metrics, piece by piece:
//! `cargo run --release -p grasptta-metrics --example prepare -- MESH... [--subdivide K]`.

use std::time::Instant;

use grasptta_geometry::io::read_mesh;
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::{sampling, voxels, Mesh};
use grasptta_metrics::{simulation, MetricsConfig, ObjectContext};

/// Splits every triangle into four at its edges' midpoints.
fn subdivide(m: &Mesh) -> Mesh {
    let mut out = Mesh {
        vertices: m.vertices.clone(),
        triangles: Vec::new(),
    };
    let mut mids = std::collections::HashMap::new();
    let mut mid = |a: u32, b: u32, out: &mut Mesh| {
        *mids.entry((a.min(b), a.max(b))).or_insert_with(|| {
            let (p, q) = (out.vertices[a as usize], out.vertices[b as usize]);
            out.vertices.push([0, 1, 2].map(|k| 0.5 * (p[k] + q[k])));
            out.vertices.len() as u32 - 1
        })
    };
    for &[a, b, c] in &m.triangles {
        let (ab, bc, ca) = (mid(a, b, &mut out), mid(b, c, &mut out), mid(c, a, &mut out));
        out.triangles
            .extend([[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]);
    }
    out
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let k = args
        .iter()
        .position(|a| a == "--subdivide")
        .map(|i| args[i + 1].parse::<usize>())
        .transpose()?
        .unwrap_or(0);
    let config = MetricsConfig::default();
    for path in args
        .iter()
        .filter(|a| !a.starts_with("--") && a.parse::<usize>().is_err())
    {
        let mut mesh = read_mesh(std::path::Path::new(path))?;
        for _ in 0..k {
            mesh = subdivide(&mesh);
        }
        let t = Instant::now();
        let query = MeshQuery::new(&mesh)?;
        let t_query = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let surface = voxels::surface(&mesh, config.voxel_pitch_m, config.surface_grid);
        let t_surface = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _ = sampling::sample_surface(&mesh, config.object_points, config.seed);
        let t_sample = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _ = simulation::decompose(&mesh, &config.simulation);
        let t_decompose = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let _ = ObjectContext::new(&mesh, config.clone())?;
        let t_all = t.elapsed().as_secs_f64();
        let origin = voxels::surface(&mesh, config.voxel_pitch_m, voxels::SurfaceGrid::Origin);
        println!(
            "{path} ×{k}: {} triangles, {:?}, {} surface voxels ({} on the origin grid) | query {t_query:.3} s, surface {t_surface:.3} s, sample {t_sample:.3} s, decompose {t_decompose:.3} s, whole context {t_all:.3} s",
            mesh.triangles.len(),
            query.inside_test(),
            surface.centres.len(),
            origin.centres.len(),
        );
    }
    Ok(())
}
