//! What grasptta sees in a mesh: its size, its edges, the inside test it needs, and a few
//! points classified inside or outside.
//!
//! ```text
//! cargo run --release -p grasptta-geometry --example inspect_mesh -- data/hard/teapot.ply
//! ```

use std::path::PathBuf;

use grasptta_geometry::io::read_mesh;
use grasptta_geometry::normals::outward_normals;
use grasptta_geometry::query::MeshQuery;
use grasptta_geometry::sampling::sample_surface;
use grasptta_geometry::topology::edge_report;
use grasptta_geometry::units::check_metres;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = PathBuf::from(std::env::args().nth(1).ok_or("usage: inspect_mesh MESH")?);
    let mut mesh = read_mesh(&path)?;
    check_metres(&mut mesh, &path, None)?; // refuses millimetres and centimetres, naming --scale
    let extent = mesh.extent();
    let edges = edge_report(&mesh);
    println!(
        "{}: {} vertices, {} triangles, {:.1} × {:.1} × {:.1} cm",
        path.display(),
        mesh.vertices.len(),
        mesh.triangles.len(),
        100.0 * extent[0],
        100.0 * extent[1],
        100.0 * extent[2]
    );
    println!(
        "edges: {} boundary, {} non-manifold, {} misoriented; watertight: {}",
        edges.boundary_edges,
        edges.nonmanifold_edges,
        edges.misoriented_edges,
        edges.is_watertight()
    );

    let query = MeshQuery::new(&mesh)?;
    println!("inside test: {:?}", query.inside_test());
    // Points 2 mm either side of the surface, along its outward normal there.
    let sample = sample_surface(&mesh, 4, 0);
    let normals = outward_normals(&mesh, &sample.points, &sample.triangles);
    for (p, n) in sample.points.iter().zip(&normals) {
        for (label, s) in [("outside", 0.002), ("inside", -0.002)] {
            let q: [f32; 3] = std::array::from_fn(|k| p[k] + s * n[k]);
            let (distance, inside) = query.distance_and_inside(q);
            println!(
                "  2 mm {label:<7}: inside {inside:<5}, {:.1} mm from the surface",
                1000.0 * distance
            );
        }
    }
    Ok(())
}
