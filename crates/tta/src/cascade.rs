//! The test-time cascade (paper Fig. 2, right): object → GraspCVAE decoder (z ~ N(0, I)) → MANO
//! → ContactNet → target map, and the adaptation of the grasps to that target.
//!
//! Tensors here are in the frame the networks see (`grasptta_pointnet::ObjectFrame`, which
//! places an object mesh in it), metres.

use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::VarMap;
use grasptta_contactnet::{ContactNet, ObjectBranch};
use grasptta_geometry::query::MeshQuery;
use grasptta_grasp_cvae::GraspCvae;
use grasptta_mano::{reference_layout as layout, ManoLayer, ManoParams, PoseSpace};
use grasptta_pointnet::{ContactMap, ObjectPoints};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::loss::{tta_loss, DepthTargets, TtaLoss, TtaWeights, WindingCarry};
use crate::sgd::SgdMomentum;

/// How grasps are adapted (paper § 4.5.3 and the released script).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The GraspCVAE's prior grasps as they are.
    None,
    /// The decoder adapted per object, reset before each one.
    Offline,
    /// The networks frozen; the 45 pose coefficients of each grasp optimised directly.
    Optm,
    /// As offline, with a ContactNet trained on hands with noisy poses (the caller loads it).
    Noise,
    /// The decoder reset once per sequence; its weights carry over from object to object.
    Online,
    /// The released script: each grasp's 61-D vector optimised directly with its loss.
    Released,
}

impl Mode {
    /// Every mode, in Table 4's order.
    pub const ALL: [Mode; 6] = [
        Mode::None,
        Mode::Offline,
        Mode::Optm,
        Mode::Noise,
        Mode::Online,
        Mode::Released,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Mode::None => "none",
            Mode::Offline => "offline",
            Mode::Optm => "optm",
            Mode::Noise => "noise",
            Mode::Online => "online",
            Mode::Released => "released",
        }
    }

    /// Parses [`Mode::name`].
    pub fn parse(s: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.name() == s)
    }
}

/// The keep-filter of the released script: a grasp is kept when its penetration volume and
/// simulation displacement are under these and it touches the object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct KeepFilter {
    /// Largest penetration volume kept, cm³ (4).
    pub max_volume_cm3: f64,
    /// Largest simulation displacement kept, cm (3).
    pub max_displacement_cm: f64,
    /// Whether a kept grasp must touch the object.
    pub require_contact: bool,
}

impl KeepFilter {
    /// The released script's thresholds: 4 cm³, 3 cm, contact required.
    pub fn released() -> Self {
        KeepFilter {
            max_volume_cm3: 4.0,
            max_displacement_cm: 3.0,
            require_contact: true,
        }
    }

    /// Whether a grasp of penetration volume `volume_cm3` (the surface grid's) and simulation
    /// displacement `displacement_cm`, touching the object or not, is kept.
    pub fn keeps(&self, volume_cm3: f64, displacement_cm: f64, contact: bool) -> bool {
        volume_cm3 < self.max_volume_cm3
            && displacement_cm < self.max_displacement_cm
            && (contact || !self.require_contact)
    }
}

/// Everything that decides a TTA run; recorded in every output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TtaConfig {
    /// The mode.
    pub mode: Mode,
    /// The loss.
    pub weights: TtaWeights,
    /// Augmented copies of the object per iteration (learning modes; paper 32).
    pub batch: usize,
    /// Optimisation steps per object (paper 10; the released script 300).
    pub iterations: usize,
    /// SGD learning rate (paper 6.25e-6).
    pub lr: f64,
    /// SGD momentum (paper 0.8).
    pub momentum: f64,
    /// Each copy is moved by U[−t, t] per axis, metres (paper 0.05).
    pub translation_m: f64,
    /// The released script's keep-filter (applied by the caller, which has the metrics).
    pub keep: Option<KeepFilter>,
    /// Which iterate of each grasp is returned.
    #[serde(default)]
    pub select: Selection,
    /// Largest norm of each step's gradient over the adapted variables (the decoder's weights;
    /// the pose coefficients in TTA-optm). None: no limit, the paper. Larger gradients are
    /// scaled down to it ([`SgdMomentum::max_grad_norm`]).
    #[serde(default)]
    pub max_grad_norm: Option<f64>,
    /// Where the latents come from, the prior grasps' and the fresh ones of a batch.
    #[serde(default)]
    pub latents: Latents,
    /// Which of ContactNet's maps L_refine aims at.
    #[serde(default)]
    pub target: Target,
}

/// The map the consistency L_refine aims at: ContactNet's, divided by its per-sample maximum
/// and held without gradient, of which hands.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// The current hands', recomputed at every iteration (the paper, the released script). The
    /// target moves with the hand, so L_TTA can rise while each step descends it: on 16 of 42
    /// validation objects the shipped networks' batch loss ended higher than it started
    /// (docs/experiments/tta.md "The target held").
    #[default]
    Current,
    /// The starting hands', computed once per object and held for every iteration: the steps
    /// descend one fixed function of the adapted variables.
    Initial,
}

/// Where the GraspCVAE's latents are drawn from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Latents {
    /// N(0, I), the paper's prior.
    #[default]
    Standard,
    /// A uniformly drawn one of the [`CODE_NEIGHBOURS`](crate::CODE_NEIGHBOURS) posterior codes of the weights
    /// (`GraspCvae::latent_codes`) whose object features are nearest the object's (as the grasp
    /// sees it, in its frame): the latents of grasps the network was trained on, of objects it
    /// sees as alike.
    Codes,
}

/// Which of a grasp's iterates TTA returns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Selection {
    /// The one after the last step (the paper).
    #[default]
    Last,
    /// The one, among the start and the state after every step, where the grasp's own L_TTA
    /// was lowest. The decoder is shared by the batch, so a step that helps most grasps can
    /// make one worse; this returns no grasp worse by its own loss than it started. The
    /// grasps returned are evaluated on the object itself: with a translated batch, their
    /// copies are the untranslated ones.
    Best,
}

impl TtaConfig {
    /// The settings `generate` uses unless told otherwise: the paper's optimiser, batch and
    /// iterations with the loss weights measured to improve the shipped networks' grasps
    /// (docs/tta.md): λ_O = [`REFINE_WEIGHT`] on L_refine (the paper's 5 throws the hand metres
    /// away in one step on this sum over points), λ_p = 20, λ_H = 1, and no translation of the
    /// copies (the networks were trained on centred objects only; ±5 cm made the adapted grasps
    /// worse).
    /// TTA-optm steps its pose coefficients with lr 1: at the decoder's 6.25e-6 they do not
    /// move at all. Not in the paper: each grasp is returned at its best iterate
    /// ([`Selection::Best`]); in the decoder modes λ_touch = TOUCH_WEIGHT pulls hands farther
    /// than 2 mm back and λ_depth = DEPTH_WEIGHT pushes out hand vertices inside the object
    /// (TTA-optm keeps contact without them, and at its lr 1 the pull diverges); TTA-offline
    /// holds the target ([`Target::Initial`]) at λ_O = [`HELD_REFINE_WEIGHT`] (TTA-online, which
    /// carries the decoder from object to object, drifts off the objects with it).
    /// [`Mode::Released`] keeps the released script's settings.
    pub fn measured(mode: Mode) -> Self {
        let mut c = Self::paper(mode);
        if mode == Mode::Released {
            return c;
        }
        c.weights.lambda_refine = REFINE_WEIGHT;
        c.weights.lambda_p = 20.0;
        c.translation_m = 0.0;
        c.select = Selection::Best;
        if mode == Mode::Optm {
            c.lr = 1.0;
        } else {
            c.weights.lambda_touch = TOUCH_WEIGHT;
            c.weights.touch_m = 0.002;
            c.weights.lambda_depth = DEPTH_WEIGHT;
            c.max_grad_norm = Some(MAX_GRAD_NORM);
        }
        if mode == Mode::Offline {
            c.target = Target::Initial;
            c.weights.lambda_refine = HELD_REFINE_WEIGHT;
        }
        c
    }

    /// The paper's settings for `mode` (§ 4.1, appendix B.3.2), or the released script's for
    /// [`Mode::Released`].
    pub fn paper(mode: Mode) -> Self {
        let released = mode == Mode::Released;
        TtaConfig {
            mode,
            weights: if released {
                TtaWeights::released()
            } else {
                TtaWeights::paper()
            },
            batch: 32,
            iterations: if released { 300 } else { 10 },
            lr: 6.25e-6,
            momentum: 0.8,
            translation_m: 0.05,
            keep: released.then(KeepFilter::released),
            select: Selection::Last,
            max_grad_norm: None,
            latents: Latents::Standard,
            target: Target::Current,
        }
    }

    /// Whether the adaptation needs the object's mesh: L_depth tests hand vertices against it.
    pub fn needs_surface(&self) -> bool {
        self.mode != Mode::None && self.weights.lambda_depth > 0.0
    }

    /// Refuses settings that cannot run.
    pub fn check(&self) -> std::result::Result<(), String> {
        let w = &self.weights;
        let finite = [
            w.lambda_refine,
            w.lambda_h,
            w.lambda_p,
            w.lambda_touch,
            w.touch_m,
            w.lambda_depth,
            self.lr,
            self.momentum,
            self.translation_m,
        ];
        if finite.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err("TTA weights, learning rate, momentum and translation must be finite and ≥ 0".into());
        }
        if self.batch == 0 || self.batch > 4096 {
            return Err(format!("TTA batch must be 1 to 4096, got {}", self.batch));
        }
        if self.iterations > 100_000 {
            return Err(format!(
                "TTA iterations must be at most 100000, got {}",
                self.iterations
            ));
        }
        if self.momentum >= 1.0 {
            return Err(format!("SGD momentum must be below 1, got {}", self.momentum));
        }
        if let Some(m) = self.max_grad_norm {
            if !(m.is_finite() && m > 0.0) {
                return Err(format!("the largest gradient norm must be finite and > 0, got {m}"));
            }
        }
        Ok(())
    }
}

/// λ_O of the `measured` preset with the current target (every mode but TTA-offline): the
/// stablest weight on 42 validation objects of a synthesised set (held out from training, not
/// a judged set) that leaves TTA's penetration volume and depth there at or under the prior's
/// (docs/experiments/tta.md "Re-scanned with per-grasp frames").
pub const REFINE_WEIGHT: f64 = 1.5e-3;

/// λ_O of the `measured` preset in TTA-offline, which holds the target ([`Target::Initial`]): of
/// three weights on the same validation objects, the one at or under the current target's
/// preset in penetration volume, depth and displacement (docs/experiments/tta.md "The target held").
pub const HELD_REFINE_WEIGHT: f64 = 1e-3;

/// λ_touch of the `measured` preset (chosen on the bundled set's training split, docs/tta.md).
pub const TOUCH_WEIGHT: f64 = 1e5;

/// λ_depth of the `measured` preset (chosen on the bundled set's training split, docs/tta.md).
pub const DEPTH_WEIGHT: f64 = 20.0;

/// The `measured` preset's largest gradient norm in the decoder modes: between the norms on the
/// bundled set's training objects whose steps stayed stable (mostly 2–200, 720 at most) and
/// those where the steps diverged (960–13,000; docs/tta.md).
pub const MAX_GRAD_NORM: f64 = 300.0;

/// The networks and hand model of the cascade.
pub struct Networks<'a> {
    /// GraspCVAE (its decoder is what the learning modes adapt).
    pub cvae: &'a GraspCvae,
    /// The GraspCVAE's variables.
    pub cvae_vars: &'a VarMap,
    /// ContactNet (frozen).
    pub contactnet: &'a ContactNet,
    /// The MANO layer in the reference layout (PCA-45, flat hand mean).
    pub layer: &'a ManoLayer,
    /// The hand's contact-prior vertex ids.
    pub prior: &'a [u32],
}

/// One iteration's loss terms (unweighted, and the weighted total).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Terms {
    /// L_TTA.
    pub total: f64,
    /// L_refine.
    pub refine: f64,
    /// L_H, m².
    pub hand_centric: f64,
    /// L_penetr, m².
    pub penetration: f64,
    /// L_touch, m².
    #[serde(default)]
    pub touch: f64,
    /// L_depth, m².
    #[serde(default)]
    pub depth: f64,
}

/// The grasps of one object before and after adaptation.
#[derive(Debug, Clone)]
pub struct Adapted {
    /// The prior grasps (no TTA), K of them, reference layout.
    pub before: ManoParams,
    /// The same latents after TTA (equal to `before` for [`Mode::None`]).
    pub after: ManoParams,
    /// The loss at the start and after each step (`iterations + 1` entries; empty for
    /// [`Mode::None`]).
    pub losses: Vec<Terms>,
    /// For each grasp, the iterate returned: 0 is the start, i the state after step i.
    pub chosen: Vec<usize>,
}

/// The prior grasps of one object and what their adaptation goes on from ([`Adapter::prior`]).
pub struct Prior {
    /// The K prior grasps, reference layout, in the networks' frame.
    pub before: ManoParams,
    /// Their latents [K, latent].
    z: Tensor,
    /// The random state after drawing them (translations and fresh latents come next).
    rng: rand_chacha::ChaCha8Rng,
}

/// Values from N(0, 1) drawn from `rng`, as a tensor of `shape` (latents [B, latent]).
fn normal(rng: &mut rand_chacha::ChaCha8Rng, shape: (usize, usize), dtype: DType, dev: &Device) -> Result<Tensor> {
    let v: Vec<f32> = (0..shape.0 * shape.1).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_vec(v, shape, dev)?.to_dtype(dtype)
}

/// Why [`Latents::Codes`] cannot run.
const NO_CODES: &str =
    "latents from codes: these GraspCVAE weights carry no posterior codes (write them with `grasptta codes`)";

/// Latents of `cvae` drawn from `rng` as `latents` says, one for each row of `f_o` [K, F]: the
/// object features of the objects (as the grasps see them) that they will be decoded with.
fn draw_latents(cvae: &GraspCvae, latents: Latents, f_o: &Tensor, rng: &mut rand_chacha::ChaCha8Rng) -> Result<Tensor> {
    match latents {
        Latents::Standard => normal(rng, (f_o.dim(0)?, cvae.config().latent), f_o.dtype(), f_o.device()),
        Latents::Codes => match cvae.latent_codes() {
            Some(codes) => codes.draw_nearest(f_o, rng),
            None => candle_core::bail!("{NO_CODES}"),
        },
    }
}

/// Test-time adaptation over a sequence of objects. Holds the decoder's weights before any
/// adaptation (to reset to) and, in online mode, the optimiser that carries over.
pub struct Adapter<'a> {
    nets: Networks<'a>,
    config: TtaConfig,
    decoder: Vec<Var>,
    initial: Vec<Tensor>,
    online: Option<SgdMomentum>,
    progress: Option<Box<dyn Fn(usize, usize) + 'a>>,
}

impl<'a> Adapter<'a> {
    /// Keeps a copy of the decoder's weights as they are now.
    pub fn new(nets: Networks<'a>, config: TtaConfig) -> Result<Self> {
        config.check().map_err(candle_core::Error::Msg)?;
        if config.latents == Latents::Codes && nets.cvae.latent_codes().is_none() {
            candle_core::bail!("{NO_CODES}");
        }
        let decoder: Vec<Var> = GraspCvae::decoder_vars(nets.cvae_vars)
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        if decoder.is_empty() {
            candle_core::bail!("the GraspCVAE has no cvae.decoder.* variables to adapt");
        }
        let initial = decoder.iter().map(|v| v.as_tensor().copy()).collect::<Result<_>>()?;
        Ok(Adapter {
            nets,
            config,
            decoder,
            initial,
            online: None,
            progress: None,
        })
    }

    /// Calls `f(done, total)` after each optimisation step (for a progress bar).
    pub fn set_progress(&mut self, f: impl Fn(usize, usize) + 'a) {
        self.progress = Some(Box::new(f));
    }

    /// The settings.
    pub fn config(&self) -> &TtaConfig {
        &self.config
    }

    /// Restores the decoder's weights to what they were at [`Adapter::new`] and forgets the
    /// online optimiser: the start of a new sequence.
    pub fn reset(&mut self) -> Result<()> {
        self.set_decoder(&self.initial)?;
        self.online = None;
        Ok(())
    }

    fn set_decoder(&self, weights: &[Tensor]) -> Result<()> {
        for (var, w) in self.decoder.iter().zip(weights) {
            var.set(w)?;
        }
        Ok(())
    }

    /// Hand vertices [B, V, 3] of reference parameter vectors [B, 61].
    fn hands(&self, params: &ManoParams) -> Result<Tensor> {
        Ok(self
            .nets
            .layer
            .forward(params)
            .map_err(candle_core::Error::wrap)?
            .vertices)
    }

    /// K = `k` grasps of one object, before and after adaptation, all randomness (latents,
    /// translations) drawn from `seed`: [`Adapter::prior`] then [`Adapter::refine`]. `object` is
    /// the object in the networks' frame as every grasp sees it (a batch of one), or as each
    /// sees it (a batch of K: the same object in frames that differ per grasp); `surfaces`
    /// likewise, one mesh or one per grasp.
    pub fn adapt(
        &mut self,
        object: &ObjectPoints,
        surfaces: Option<&[&MeshQuery]>,
        k: usize,
        seed: u64,
    ) -> Result<Adapted> {
        let prior = self.prior(object, k, seed)?;
        self.refine(object, surfaces, prior)
    }

    /// The K = `k` prior grasps of `object` (the "before" of [`Adapter::adapt`], which says
    /// what `object` is), with the latents and random state the adaptation goes on from.
    /// Separate so that a caller can work on the prior grasps (measure them) while
    /// [`Adapter::refine`] runs.
    pub fn prior(&mut self, object: &ObjectPoints, k: usize, seed: u64) -> Result<Prior> {
        if k == 0 {
            candle_core::bail!("ask for at least one grasp");
        }
        if object.batch() != 1 && object.batch() != k {
            candle_core::bail!(
                "adapt takes one object, as all {k} grasps see it or as each does: a batch of 1 or {k}, not {}",
                object.batch()
            );
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let f_o = self.grasp_features(object, k)?;
        let z = draw_latents(self.nets.cvae, self.config.latents, &f_o, &mut rng)?;
        let cvae = self.nets.cvae;
        let decode =
            |z: &Tensor, f_o: &Tensor| -> Result<ManoParams> { cvae.hand_params(&cvae.decode(z, f_o)?.detach()) };
        // "Before" is always the network as given: offline and noise reset the decoder first;
        // online decodes with the initial weights and goes on from the adapted ones.
        let before = match self.config.mode {
            Mode::Offline | Mode::Noise => {
                self.reset()?;
                decode(&z, &f_o)?
            }
            Mode::Online => {
                let adapted: Vec<Tensor> = self
                    .decoder
                    .iter()
                    .map(|v| v.as_tensor().copy())
                    .collect::<Result<_>>()?;
                self.set_decoder(&self.initial)?;
                let before = decode(&z, &f_o)?;
                self.set_decoder(&adapted)?;
                before
            }
            Mode::None | Mode::Optm | Mode::Released => decode(&z, &f_o)?,
        };
        Ok(Prior { before, z, rng })
    }

    /// The GraspCVAE's object features of K grasps [K, F], from `object` as all see it (one
    /// encoder pass: BatchNorm is in evaluation mode, so the copies' features are equal) or as
    /// each does.
    fn grasp_features(&self, object: &ObjectPoints, k: usize) -> Result<Tensor> {
        let f_o = self.nets.cvae.object_feature(object, false)?.detach();
        match object.batch() {
            1 => f_o.repeat((k, 1)),
            _ => Ok(f_o),
        }
    }

    /// Adapts the prior grasps of `object` that [`Adapter::prior`] drew (the same `object`).
    /// `surfaces` are the object's mesh in the networks' frame where the points were sampled
    /// (one, or one per grasp, as `object`): L_depth's inside test and closest points, needed
    /// when λ_depth > 0.
    pub fn refine(&mut self, object: &ObjectPoints, surfaces: Option<&[&MeshQuery]>, prior: Prior) -> Result<Adapted> {
        let Prior { before, z, mut rng } = prior;
        let k = before.batch();
        if object.batch() != 1 && object.batch() != k {
            candle_core::bail!("{k} prior grasps, and an object batch of {}", object.batch());
        }
        match surfaces {
            None if self.config.needs_surface() => {
                candle_core::bail!("λ_depth > 0 needs the object's mesh: pass its surface, or set λ_depth to 0")
            }
            Some(s) if s.len() != object.batch() => {
                candle_core::bail!("{} surfaces for an object batch of {}", s.len(), object.batch())
            }
            _ => {}
        }
        let (after, losses, chosen) = match self.config.mode {
            Mode::None => (before.clone(), Vec::new(), vec![0; k]),
            Mode::Offline | Mode::Noise | Mode::Online => self.learn(object, surfaces, &z, &mut rng)?,
            Mode::Optm | Mode::Released => self.optimise(&cycled(object, k)?, surfaces, &before)?,
        };
        Ok(Adapted {
            before,
            after,
            losses,
            chosen,
        })
    }

    /// The learning modes: the object under random translations, the decoder updated by SGD on
    /// L_TTA for `iterations` steps. The batch is the grasps asked for (latents `z` [K, latent])
    /// and, up to `batch` copies, grasps of fresh latents: the grasps returned are among those
    /// adapted. Where each grasp sees the object in its own frame, the fresh copies take those
    /// frames in turn. Object features and ContactNet's object branch do not change across
    /// iterations (the encoders are frozen), so they are computed once.
    fn learn(
        &mut self,
        object: &ObjectPoints,
        surfaces: Option<&[&MeshQuery]>,
        z: &Tensor,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Outcome> {
        let c = self.config;
        let (dtype, dev) = (object.xyz().dtype(), object.xyz().device().clone());
        let k = z.dim(0)?;
        let size = c.batch.max(k);
        // Drawn for every copy whatever the selection, so that both see the same fresh latents.
        let t: Vec<f32> = (0..size * 3)
            .map(|i| {
                let t = rng.random_range(-c.translation_m..=c.translation_m) as f32;
                if c.select == Selection::Best && i < 3 * k {
                    0.0
                } else {
                    t
                }
            })
            .collect();
        let shifts: Vec<[f32; 3]> = t.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        let t = Tensor::from_vec(t, (size, 3), &dev)?.to_dtype(dtype)?;
        let batch = cycled(object, size)?.translated(&t)?;
        let surfaces: Option<Vec<&MeshQuery>> = surfaces.map(|s| (0..size).map(|j| s[j % s.len()]).collect());
        let f_o = self.nets.cvae.object_feature(&batch, false)?.detach();
        let z = match size - k {
            0 => z.clone(),
            fresh => {
                let more = draw_latents(self.nets.cvae, c.latents, &f_o.narrow(0, k, fresh)?, rng)?;
                Tensor::cat(&[z, &more], 0)?
            }
        };
        let branch = self.nets.contactnet.object_branch(&batch)?;
        let mut opt = match (c.mode, self.online.take()) {
            (Mode::Online, Some(opt)) => opt,
            _ => SgdMomentum::new(self.decoder.clone(), c.lr, c.momentum).with_max_grad_norm(c.max_grad_norm),
        };
        let mut best = BestIterates::new(k);
        let mut losses = Vec::with_capacity(c.iterations + 1);
        let mut state = RunState {
            targets: Targets::new(&branch, c.target),
            carry: WindingCarry::default(),
        };
        for i in 0..=c.iterations {
            let vector = self.nets.cvae.decode(&z, &f_o)?;
            let params = self.nets.cvae.hand_params(&vector)?;
            let loss = self.loss(
                &batch,
                surfaces.as_deref(),
                Some(&shifts),
                &mut state,
                &self.hands(&params)?,
                i,
            )?;
            best.offer(i, &loss.per_sample, &vector)?;
            losses.push(Terms::of(&loss)?);
            if i < c.iterations {
                self.step(&loss, &mut opt, i)?;
            }
        }
        if c.mode == Mode::Online {
            self.online = Some(opt);
        }
        let (after, chosen) = match c.select {
            Selection::Best => best.finish(dtype, &dev)?,
            // The decoder as the last step left it, on the object itself.
            Selection::Last => {
                let f_o = self.grasp_features(object, k)?;
                let vector = self.nets.cvae.decode(&z.narrow(0, 0, k)?, &f_o)?.detach();
                (vector, vec![c.iterations; k])
            }
        };
        Ok((self.nets.cvae.hand_params(&after)?, losses, chosen))
    }

    /// The direct modes: optm optimises each grasp's 45 pose coefficients, released its whole
    /// 61-D vector, on the object itself (no augmentation: each grasp is its own variable).
    fn optimise(&self, objects: &ObjectPoints, surfaces: Option<&[&MeshQuery]>, start: &ManoParams) -> Result<Outcome> {
        let c = self.config;
        let branch = self.nets.contactnet.object_branch(objects)?;
        let var = match c.mode {
            Mode::Optm => Var::from_tensor(&start.hand_pose)?,
            _ => Var::from_tensor(&start.to_reference_vector().map_err(candle_core::Error::wrap)?)?,
        };
        let params_of = |v: &Tensor| -> Result<ManoParams> {
            let p = if c.mode == Mode::Optm {
                ManoParams::new(
                    start.betas.clone(),
                    start.global_orient.clone(),
                    v.clone(),
                    start.transl.clone(),
                    PoseSpace::Pca(layout::HAND_POSE.len()),
                )
            } else {
                ManoParams::from_reference_vector(v)
            };
            p.map_err(candle_core::Error::wrap)
        };
        let k = objects.batch();
        let mut opt = SgdMomentum::new(vec![var.clone()], c.lr, c.momentum).with_max_grad_norm(c.max_grad_norm);
        let mut best = BestIterates::new(k);
        let mut losses = Vec::with_capacity(c.iterations + 1);
        let mut state = RunState {
            targets: Targets::new(&branch, c.target),
            carry: WindingCarry::default(),
        };
        for i in 0..=c.iterations {
            let params = params_of(var.as_tensor())?;
            let loss = self.loss(objects, surfaces, None, &mut state, &self.hands(&params)?, i)?;
            let vector = params.to_reference_vector().map_err(candle_core::Error::wrap)?;
            best.offer(i, &loss.per_sample, &vector)?;
            losses.push(Terms::of(&loss)?);
            if i < c.iterations {
                self.step(&loss, &mut opt, i)?;
            }
        }
        let (after, chosen) = match c.select {
            Selection::Best => {
                let (v, chosen) = best.finish(objects.xyz().dtype(), objects.xyz().device())?;
                (
                    ManoParams::from_reference_vector(&v).map_err(candle_core::Error::wrap)?,
                    chosen,
                )
            }
            Selection::Last => (params_of(&var.as_tensor().detach())?, vec![c.iterations; k]),
        };
        Ok((after, losses, chosen))
    }

    /// L_TTA of `hand` [B, V, 3] against `objects` (same batch, row b moved by `shifts[b]` from
    /// where its surface lies; one surface for all rows or one per row), aiming at the map
    /// the run's `state` gives for these hands, L_depth's inside tests carried from its previous
    /// iterate. A loss that is not finite stops the run.
    fn loss(
        &self,
        objects: &ObjectPoints,
        surfaces: Option<&[&MeshQuery]>,
        shifts: Option<&[[f32; 3]]>,
        state: &mut RunState,
        hand: &Tensor,
        iteration: usize,
    ) -> Result<TtaLoss> {
        let target = state.targets.of(self.nets.contactnet, hand)?;
        let depth = match surfaces {
            Some(s) if self.config.needs_surface() => Some(DepthTargets::carried(
                s,
                hand,
                self.nets.layer.faces(),
                shifts,
                &mut state.carry,
            )?),
            _ => None,
        };
        let loss = tta_loss(
            objects.xyz(),
            depth.as_ref(),
            hand,
            self.nets.layer.faces(),
            self.nets.prior,
            &target,
            &self.config.weights,
        )?;
        let total = loss.total.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        if !total.is_finite() {
            candle_core::bail!(
                "the TTA loss is not finite at iteration {iteration} ({:?}): lower --lr or the loss weights",
                Terms::of(&loss)?
            );
        }
        Ok(loss)
    }

    /// One SGD step on `loss`.
    fn step(&self, loss: &TtaLoss, opt: &mut SgdMomentum, iteration: usize) -> Result<()> {
        opt.step(&loss.total.backward()?)?;
        if let Some(f) = &self.progress {
            f(iteration + 1, self.config.iterations);
        }
        Ok(())
    }
}

/// What one object's iterations carry from step to step: the maps L_refine aims at and
/// L_depth's inside tests.
struct RunState<'a> {
    targets: Targets<'a>,
    carry: WindingCarry,
}

/// The maps L_refine aims at over one object's iterations: ContactNet's, normalised per
/// sample and without gradient, of the hands it is given or, with [`Target::Initial`], of the
/// first hands asked for, held.
struct Targets<'a> {
    branch: &'a ObjectBranch,
    target: Target,
    held: Option<ContactMap>,
}

impl<'a> Targets<'a> {
    fn new(branch: &'a ObjectBranch, target: Target) -> Self {
        Targets {
            branch,
            target,
            held: None,
        }
    }

    /// The target for `hand` [B, V, 3].
    fn of(&mut self, contactnet: &ContactNet, hand: &Tensor) -> Result<ContactMap> {
        if let Some(map) = &self.held {
            return Ok(map.clone());
        }
        let map = contactnet.contact_map_with(self.branch, &hand.detach())?.normalised()?;
        if self.target == Target::Initial {
            self.held = Some(map.clone());
        }
        Ok(map)
    }
}

/// `size` rows of `object`'s clouds taken in turn (a batch of one repeated).
fn cycled(object: &ObjectPoints, size: usize) -> Result<ObjectPoints> {
    let b = object.batch();
    object.rows(&(0..size).map(|j| j % b).collect::<Vec<_>>())
}

/// A mode's result: the grasps after TTA, the loss at each iterate, each grasp's chosen iterate.
type Outcome = (ManoParams, Vec<Terms>, Vec<usize>);

impl Terms {
    fn of(loss: &TtaLoss) -> Result<Terms> {
        let value = |t: &Tensor| -> Result<f64> { t.to_dtype(DType::F64)?.to_scalar::<f64>() };
        Ok(Terms {
            total: value(&loss.total)?,
            refine: value(&loss.refine)?,
            hand_centric: value(&loss.hand_centric)?,
            penetration: value(&loss.penetration)?,
            touch: value(&loss.touch)?,
            depth: value(&loss.depth)?,
        })
    }
}

/// The iterate of each of the first K grasps of a batch where its own L_TTA was lowest.
struct BestIterates {
    loss: Vec<f64>,
    vectors: Vec<Vec<f64>>,
    chosen: Vec<usize>,
}

impl BestIterates {
    fn new(k: usize) -> Self {
        BestIterates {
            loss: vec![f64::INFINITY; k],
            vectors: vec![Vec::new(); k],
            chosen: vec![0; k],
        }
    }

    /// Iterate `i`: per-sample losses [B] and parameter vectors [B, W] (decoder outputs or
    /// reference vectors), B ≥ K. A tie keeps the earlier iterate.
    fn offer(&mut self, i: usize, per_sample: &Tensor, vectors: &Tensor) -> Result<()> {
        let k = self.loss.len();
        let loss: Vec<f64> = per_sample.narrow(0, 0, k)?.to_dtype(DType::F64)?.to_vec1()?;
        let mut rows: Option<Vec<Vec<f64>>> = None;
        for (j, &l) in loss.iter().enumerate() {
            if l < self.loss[j] {
                let rows = match &mut rows {
                    Some(r) => r,
                    None => rows.insert(vectors.narrow(0, 0, k)?.detach().to_dtype(DType::F64)?.to_vec2()?),
                };
                self.loss[j] = l;
                self.vectors[j] = std::mem::take(&mut rows[j]);
                self.chosen[j] = i;
            }
        }
        Ok(())
    }

    /// The chosen vectors [K, W] and iterates.
    fn finish(self, dtype: DType, dev: &Device) -> Result<(Tensor, Vec<usize>)> {
        let k = self.vectors.len();
        let flat: Vec<f64> = self.vectors.into_iter().flatten().collect();
        let width = flat.len() / k;
        Ok((Tensor::from_vec(flat, (k, width), dev)?.to_dtype(dtype)?, self.chosen))
    }
}
