//! The license-free procedural right hand (work in progress).
