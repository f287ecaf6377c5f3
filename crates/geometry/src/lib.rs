//! Triangle meshes for grasptta.
//!
//! [`Mesh`] (f32 vertices in metres, u32 triangles) is the CPU-side type that file I/O, metrics,
//! simulation and rendering share. This crate reads OBJ, PLY, STL and OFF and writes OBJ and PLY
//! ([`io`]), refuses meshes that are not in metres ([`units`]), computes vertex and face normals
//! ([`normals`]), checks watertightness ([`topology`]), samples surfaces ([`sampling`]), finds
//! nearest neighbours ([`neighbours`]), tests inside by winding number ([`winding`]), finds
//! self-intersections ([`intersect`]), finds an object's canonical frame ([`frame`]), draws meshes with a small z-buffer renderer ([`render`]),
//! and gives the contact quantities as differentiable candle tensors ([`contact`]).

#![warn(missing_docs)]

pub mod contact;
pub mod frame;
pub mod intersect;
pub mod io;
pub mod mesh;
pub mod neighbours;
pub mod normals;
pub mod open_edges;
pub mod query;
pub mod render;
pub mod sampling;
pub mod shapes;
pub mod topology;
pub mod units;
pub mod voxels;
pub mod winding;

pub use mesh::{GeometryError, Mesh};

/// The README's example, compiled and run as a doc test.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeDoctests;
