//! `grasptta hand …` and the current demo.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use candle_core::{DType, Device, Tensor};
use clap::{Subcommand, ValueEnum};
use grasptta_geometry::render::{render_views, RenderItem, View};
use grasptta_geometry::{io::write_mesh, topology::edge_report, Mesh};
use grasptta_mano::params::ParamsFile;
use grasptta_mano::procedural::poses::{random_pca_coefficients, NamedPose};
use grasptta_mano::{format, import, procedural, LayerOptions, ManoLayer, ManoModel, ManoParams, PoseSpace, Side};

/// The default hand, embedded so the tool works from any directory.

#[derive(Subcommand)]
pub enum HandCommand {
    /// Converts the licensed MANO pickle (MANO_RIGHT.pkl / MANO_LEFT.pkl) to a grasptta hand file.
    Import {
        /// The MANO pickle.
        pkl: PathBuf,
        /// Output safetensors file.
        #[arg(short, long)]
        out: PathBuf,
        /// Override the side guessed from the file name.
        #[arg(long)]
        side: Option<SideArg>,
    },
    /// Builds the license-free procedural hand (deterministic).
    Build {
        /// Output file.
        #[arg(short, long, default_value = procedural::DEFAULT_HAND_PATH)]
        out: PathBuf,
    },
    /// Prints a hand file's counts, watertightness, dimensions and regions.
    Info {
        /// Hand file (default: the bundled procedural hand).
        file: Option<PathBuf>,
        /// Machine-readable output.
        #[arg(long)]
        json: bool,
    },
    /// Poses a hand from a parameter JSON file and writes the mesh (.obj or .ply).
    Export {
        /// Hand file (default: the bundled procedural hand).
        #[arg(long)]
        hand: Option<PathBuf>,
        /// Parameters: betas, global_orient, hand_pose, transl, pose_space, flat_hand_mean.
        #[arg(long)]
        params: PathBuf,
        /// Output mesh, .obj or .ply.
        #[arg(long)]
        out: PathBuf,
    },
    /// Draws three views of a posed hand to a PNG.
    Render {
        /// Hand file (default: the bundled procedural hand).
        #[arg(long)]
        hand: Option<PathBuf>,
        /// Pose to draw.
        #[arg(long, value_enum, default_value = "flat")]
        pose: PoseArg,
        /// Seed for `--pose random`.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Colour the contact-prior regions.
        #[arg(long)]
        regions: bool,
        /// Panel size in pixels, 16 to 4096 (three panels side by side: 4096 makes a 150 MB image).
        #[arg(long, default_value_t = 400, value_parser = clap::value_parser!(u32).range(16..=4096))]
        size: u32,
        /// Output PNG.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub enum SideArg {
    Right,
    Left,
}

#[derive(Clone, Copy, PartialEq, ValueEnum)]
pub enum PoseArg {
    /// Rest pose.
    Flat,
    /// Closed fist (procedural hand only).
    Fist,
    /// Thumb–index pinch (procedural hand only).
    Pinch,
    /// Random PCA coefficients ~ N(0, 1) on the first 10 components.
    Random,
}

pub fn run(cmd: HandCommand) -> Result<()> {
    match cmd {
        HandCommand::Import { pkl, out, side } => {
            let side = side.map(|s| match s {
                SideArg::Right => Side::Right,
                SideArg::Left => Side::Left,
            });
            let model = import::import_pickle(&pkl, side)?;
            format::save(&model, &out)?;
            say!(
                "wrote {} ({} hand, {} vertices, {} faces, {} betas, regions: {})",
                out.display(),
                model.side.as_str(),
                model.num_vertices(),
                model.faces.len(),
                model.num_betas,
                if model.regions.is_empty() {
                    "none (not the official topology)".to_string()
                } else {
                    model.regions.keys().cloned().collect::<Vec<_>>().join(", ")
                }
            );
            Ok(())
        }
        HandCommand::Build { out } => {
            let model = procedural::build();
            format::save(&model, &out)?;
            say!(
                "wrote {} ({} vertices, {} faces)",
                out.display(),
                model.num_vertices(),
                model.faces.len()
            );
            Ok(())
        }
        HandCommand::Info { file, json } => {
            let model = format::load_hand(file.as_deref())?;
            let info = hand_info(&model)?;
            if json {
                say!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                print_info(&info)?;
            }
            Ok(())
        }
        HandCommand::Export { hand, params, out } => {
            let model = format::load_hand(hand.as_deref())?;
            let p = ParamsFile::read(&params)?;
            let layer = ManoLayer::new(&model, p.layer_options()?, DType::F64, &Device::Cpu)?;
            let mesh = posed_mesh(&layer, &p.to_params(model.num_betas, DType::F64, &Device::Cpu)?)?;
            write_mesh(&out, &mesh, None)?;
            say!("wrote {}", out.display());
            Ok(())
        }
        HandCommand::Render {
            hand,
            pose,
            seed,
            regions,
            size,
            out,
        } => {
            let model = format::load_hand(hand.as_deref())?;
            let mesh = pose_mesh(&model, pose, seed)?;
            render_hand(&model, &mesh, regions, size, &out)?;
            say!("wrote {}", out.display());
            Ok(())
        }
    }
}

fn is_procedural(model: &ManoModel) -> bool {
    model
        .source
        .contains(procedural::BUILDER_VERSION.split(' ').next().unwrap_or("procedural"))
}

/// One posed hand mesh.
fn posed_mesh(layer: &ManoLayer, params: &ManoParams) -> Result<Mesh> {
    let out = layer.forward(params)?;
    Ok(out.to_meshes(layer.faces())?.remove(0))
}

/// The mesh of a named or random pose.
pub fn pose_mesh(model: &ManoModel, pose: PoseArg, seed: u64) -> Result<Mesh> {
    let dev = Device::Cpu;
    let (space, hand_pose): (PoseSpace, Vec<f64>) = match pose {
        PoseArg::Flat => (PoseSpace::AxisAngle, vec![0.0; 45]),
        PoseArg::Random => (PoseSpace::Pca(10), random_pca_coefficients(10, seed)),
        PoseArg::Fist | PoseArg::Pinch => {
            if !is_procedural(model) {
                bail!("--pose fist/pinch are defined on the procedural hand's joint axes; for '{}' use --pose flat or random, or `hand export --params`", model.name);
            }
            let named = if pose == PoseArg::Fist {
                NamedPose::Fist
            } else {
                NamedPose::Pinch
            };
            (PoseSpace::AxisAngle, procedural::named_hand_pose(named).to_vec())
        }
    };
    // Flat and named poses are absolute; random PCA poses are about the mean.
    let flat_hand_mean = pose != PoseArg::Random;
    let opts = LayerOptions {
        pose_space: space,
        flat_hand_mean,
        ignore_betas: false,
        with_fingertips: true,
    };
    let layer = ManoLayer::new(model, opts, DType::F64, &dev)?;
    let z = |n: usize| Tensor::zeros((1, n), DType::F64, &dev);
    let params = ManoParams::new(
        z(model.num_betas)?,
        z(3)?,
        Tensor::from_vec(hand_pose, (1, space.dim()), &dev)?,
        z(3)?,
        space,
    )?;
    posed_mesh(&layer, &params)
}

/// Region colours: thumb, index, middle, ring, pinky, palm.
const REGION_COLOURS: [[u8; 3]; 6] = [
    [230, 80, 60],
    [240, 170, 40],
    [90, 180, 80],
    [60, 140, 220],
    [150, 90, 210],
    [240, 110, 170],
];

pub fn render_hand(model: &ManoModel, mesh: &Mesh, regions: bool, size: u32, out: &Path) -> Result<()> {
    let colours: Option<Vec<[u8; 3]>> = regions.then(|| {
        let mut c = vec![[200u8, 170, 150]; mesh.vertices.len()];
        for (k, name) in grasptta_mano::model::REGION_NAMES.iter().enumerate() {
            for &i in model.regions.get(*name).into_iter().flatten() {
                c[i as usize] = REGION_COLOURS[k];
            }
        }
        c
    });
    let img = render_views(
        &[RenderItem {
            mesh,
            colours: colours.as_deref(),
        }],
        &View::hand_views(),
        size,
    );
    img.save_png(out)?;
    Ok(())
}

#[derive(serde::Serialize)]
pub struct HandInfo {
    name: String,
    side: String,
    source: String,
    licence: String,
    vertices: usize,
    faces: usize,
    watertight: bool,
    boundary_edges: usize,
    nonmanifold_edges: usize,
    extent_m: [f32; 3],
    wrist_to_middle_tip_m: f64,
    num_betas: usize,
    posedirs_zero: bool,
    regions: Vec<(String, usize)>,
    fingers: Vec<(String, usize)>,
    fingertips: [u32; 5],
}

pub fn hand_info(model: &ManoModel) -> Result<HandInfo> {
    let mesh = model.template_mesh();
    let r = edge_report(&mesh);
    let v = model.num_vertices();
    let wrist: Vec<f64> = (0..3)
        .map(|c| (0..v).map(|i| model.j_regressor[i] * model.v_template[3 * i + c]).sum())
        .collect();
    let tip = &model.v_template[3 * model.fingertips[2] as usize..3 * model.fingertips[2] as usize + 3];
    let length = ((tip[0] - wrist[0]).powi(2) + (tip[1] - wrist[1]).powi(2) + (tip[2] - wrist[2]).powi(2)).sqrt();
    Ok(HandInfo {
        name: model.name.clone(),
        side: model.side.as_str().into(),
        source: model.source.clone(),
        licence: model.licence.clone(),
        vertices: v,
        faces: model.faces.len(),
        watertight: r.is_watertight(),
        boundary_edges: r.boundary_edges,
        nonmanifold_edges: r.nonmanifold_edges,
        extent_m: mesh.extent(),
        wrist_to_middle_tip_m: length,
        num_betas: model.num_betas,
        posedirs_zero: model.posedirs.iter().all(|&x| x == 0.0),
        regions: model.regions.iter().map(|(k, v)| (k.clone(), v.len())).collect(),
        fingers: model.fingers.iter().map(|(k, v)| (k.clone(), v.len())).collect(),
        fingertips: model.fingertips,
    })
}

pub fn print_info(i: &HandInfo) -> anyhow::Result<()> {
    say!(
        "{} ({} hand)\n  source:  {}\n  licence: {}",
        i.name,
        i.side,
        i.source,
        i.licence
    );
    say!(
        "  {} vertices, {} faces; watertight: {} ({} boundary, {} non-manifold edges)",
        i.vertices,
        i.faces,
        i.watertight,
        i.boundary_edges,
        i.nonmanifold_edges
    );
    say!(
        "  extent (m): {:.4} x {:.4} x {:.4}; wrist to middle fingertip: {:.1} cm",
        i.extent_m[0],
        i.extent_m[1],
        i.extent_m[2],
        100.0 * i.wrist_to_middle_tip_m
    );
    say!(
        "  {} shape components; pose correctives: {}",
        i.num_betas,
        if i.posedirs_zero { "none (zero)" } else { "yes" }
    );
    let list = |v: &[(String, usize)]| {
        v.iter()
            .map(|(k, n)| format!("{k} ({n})"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    say!("  contact-prior regions: {}", list(&i.regions));
    say!("  finger sets: {}", list(&i.fingers));
    say!("  fingertips (thumb, index, middle, ring, pinky): {:?}", i.fingertips);
    Ok(())
}
