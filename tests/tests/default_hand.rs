//! The committed default hand is what `grasptta hand build` makes.

use std::path::Path;

use grasptta_mano::{format, procedural};

#[test]
fn committed_default_hand_is_the_builders_output() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join(procedural::DEFAULT_HAND_PATH);
    let committed = format::load(&path).expect("the committed default hand is readable");
    let built = procedural::build();
    // Compared as models (every array, region and metadata entry), exactly: the builder is
    // deterministic; a change to it must come with `grasptta hand build` and a new file.
    assert!(
        committed == built,
        "the committed default hand differs from the builder's output: run `cargo run --release -- hand build`"
    );
    assert_eq!(
        std::fs::read(&path).unwrap(),
        format::to_bytes(&built).unwrap(),
        "same model, different bytes"
    );
}
