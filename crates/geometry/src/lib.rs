//! Triangle meshes for grasptta.
//!
//! [`Mesh`] (f32 vertices in metres, u32 triangles) is the CPU-side type that file I/O, metrics,
//! simulation and rendering share. This crate reads and writes OBJ and PLY ([`io`]), computes
//! vertex and face normals ([`normals`]), checks watertightness ([`topology`]) and draws meshes
//! with a small software z-buffer renderer ([`render`]) and finds self-intersections
//! ([`intersect`]).

#![warn(missing_docs)]

pub mod intersect;
pub mod io;
pub mod mesh;
pub mod normals;
pub mod render;
pub mod topology;

pub use mesh::{GeometryError, Mesh};
