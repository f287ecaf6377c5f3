//! STN3d and the PointNet encoder (docs/method.md "Networks"), points-major: points `[B, N, C]`,
//! metres, in the object's frame; features `[B, C']` (global) and `[B, N, 64]` (per point).

use std::collections::HashMap;

use candle_core::{Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::layers::{BatchNorm, Dense};

/// Widths of one PointNet encoder. Every width is a field; `reference` gives the paper's.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointNetConfig {
    /// Input channels per point: xyz, then extra channels (the object encoder's bounding-box
    /// diagonal) that bypass the spatial transform.
    pub channels: usize,
    /// Whether the encoder starts with the spatial transformer. The GraspCVAE encoders have
    /// one; the released ContactNet's do not (docs/method.md "Networks", correction). Without it the
    /// `stn_*` widths are unused.
    #[serde(default = "yes")]
    pub stn: bool,
    /// Channels the STN sees: 3 (xyz only, as docs/method.md says) or all of them.
    pub stn_channels: usize,
    /// The STN's point-wise widths (reference 64, 128, 1024).
    pub stn_widths: [usize; 3],
    /// The STN's fully connected widths before the 9 outputs (reference 512, 256).
    pub stn_fc: [usize; 2],
    /// The encoder's point-wise widths (reference 64, 128, 1024): the first is the per-point
    /// (local) feature, the last the global feature.
    pub widths: [usize; 3],
}

impl PointNetConfig {
    /// The paper's widths for `channels` input channels.
    pub fn reference(channels: usize) -> Self {
        PointNetConfig {
            channels,
            stn: true,
            stn_channels: 3,
            stn_widths: [64, 128, 1024],
            stn_fc: [512, 256],
            widths: [64, 128, 1024],
        }
    }

    /// The `default` preset's widths for `channels` input channels: a quarter of the
    /// reference's STN and half its last encoder layer, sized for training on two CPU cores.
    pub fn default_preset(channels: usize) -> Self {
        PointNetConfig {
            channels,
            stn: true,
            stn_channels: 3,
            stn_widths: [32, 64, 256],
            stn_fc: [128, 64],
            widths: [64, 128, 512],
        }
    }

    /// The released ContactNet's encoders: no STN, xyz only (3 channels), reference widths.
    pub fn reference_without_stn() -> Self {
        PointNetConfig {
            stn: false,
            ..Self::reference(3)
        }
    }

    /// Width of the global feature.
    pub fn global(&self) -> usize {
        self.widths[2]
    }

    /// Width of the per-point feature.
    pub fn local(&self) -> usize {
        self.widths[0]
    }

    /// Reads the widths from the shapes of a state dict's tensors under `prefix` (e.g.
    /// `obj_encoder.`); `None` when the keys are not there. The STN is detected from the keys:
    /// no `{prefix}stn.*` tensor means none (the released ContactNet).
    pub fn infer(tensors: &HashMap<String, Tensor>, prefix: &str) -> Option<Self> {
        let shape = |name: &str| {
            tensors
                .get(&format!("{prefix}{name}.weight"))
                .map(|t| t.dims().to_vec())
        };
        let out_in = |name: &str| shape(name).map(|d| (d[0], d[1]));
        let (w1, channels) = out_in("conv1")?;
        let (w2, _) = out_in("conv2")?;
        let (w3, _) = out_in("conv3")?;
        let stn_prefix = format!("{prefix}stn.");
        let widths = [w1, w2, w3];
        if !tensors.keys().any(|k| k.starts_with(&stn_prefix)) {
            return Some(PointNetConfig {
                channels,
                stn: false,
                widths,
                ..Self::reference(channels)
            });
        }
        let (s1, stn_channels) = out_in("stn.conv1")?;
        let (s2, _) = out_in("stn.conv2")?;
        let (s3, _) = out_in("stn.conv3")?;
        let (f1, _) = out_in("stn.fc1")?;
        let (f2, _) = out_in("stn.fc2")?;
        Some(PointNetConfig {
            channels,
            stn: true,
            stn_channels,
            stn_widths: [s1, s2, s3],
            stn_fc: [f1, f2],
            widths,
        })
    }
}

/// The spatial transformer: predicts a 3×3 matrix per cloud (identity plus a learnt offset).
#[derive(Debug, Clone)]
pub struct Stn3d {
    conv1: Dense,
    conv2: Dense,
    conv3: Dense,
    fc1: Dense,
    fc2: Dense,
    fc3: Dense,
    bn1: BatchNorm,
    bn2: BatchNorm,
    bn3: BatchNorm,
    bn4: BatchNorm,
    bn5: BatchNorm,
}

impl Stn3d {
    /// Builds the STN under `vb` with the reference key names (`conv1..3`, `fc1..3`, `bn1..5`).
    pub fn new(vb: VarBuilder, c: &PointNetConfig) -> Result<Self> {
        let [s1, s2, s3] = c.stn_widths;
        let [f1, f2] = c.stn_fc;
        Ok(Stn3d {
            conv1: Dense::conv(vb.pp("conv1"), c.stn_channels, s1)?,
            conv2: Dense::conv(vb.pp("conv2"), s1, s2)?,
            conv3: Dense::conv(vb.pp("conv3"), s2, s3)?,
            fc1: Dense::linear(vb.pp("fc1"), s3, f1)?,
            fc2: Dense::linear(vb.pp("fc2"), f1, f2)?,
            fc3: Dense::linear(vb.pp("fc3"), f2, 9)?,
            bn1: BatchNorm::new(vb.pp("bn1"), s1)?,
            bn2: BatchNorm::new(vb.pp("bn2"), s2)?,
            bn3: BatchNorm::new(vb.pp("bn3"), s3)?,
            bn4: BatchNorm::new(vb.pp("bn4"), f1)?,
            bn5: BatchNorm::new(vb.pp("bn5"), f2)?,
        })
    }

    /// The transform of each cloud `x` [B, N, stn_channels] → [B, 3, 3]; points are then
    /// transformed as row vectors, p' = p·T.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let b = x.dims()[0];
        let h = self.conv1.forward_bn_relu(x, &self.bn1, train)?;
        let h = self.conv2.forward_bn_relu(&h, &self.bn2, train)?;
        let g = self.conv3.forward_bn_max(&h, &self.bn3, train, true)?;
        let g = self.fc1.forward_bn_relu(&g, &self.bn4, train)?;
        let g = self.fc2.forward_bn_relu(&g, &self.bn5, train)?;
        let identity = Tensor::eye(3, g.dtype(), g.device())?.reshape(9)?;
        self.fc3.forward(&g)?.broadcast_add(&identity)?.reshape((b, 3, 3))
    }
}

/// What the encoder returns.
#[derive(Debug, Clone)]
pub struct PointFeatures {
    /// Global feature (max over points of the last layer, no ReLU), [B, widths\[2\]].
    pub global: Tensor,
    /// Per-point feature after the first layer, [B, N, widths\[0\]].
    pub local: Tensor,
}

impl PointFeatures {
    /// The reference's per-point features [global repeated ; local], [B, N, global + local].
    pub fn global_local(&self) -> Result<Tensor> {
        let (b, n, _) = self.local.dims3()?;
        let g = self.global.unsqueeze(1)?.broadcast_as((b, n, self.global.dims()[1]))?;
        Tensor::cat(&[&g, &self.local], 2)
    }
}

/// The PointNet encoder: STN on xyz (when configured), the extra channels appended, three
/// point-wise layers, max-pool.
#[derive(Debug, Clone)]
pub struct PointNetEncoder {
    config: PointNetConfig,
    stn: Option<Stn3d>,
    conv1: Dense,
    conv2: Dense,
    conv3: Dense,
    bn1: BatchNorm,
    bn2: BatchNorm,
    bn3: BatchNorm,
}

impl PointNetEncoder {
    /// Builds the encoder under `vb` with the reference key names (`stn.*`, `conv1..3`, `bn1..3`).
    pub fn new(vb: VarBuilder, config: &PointNetConfig) -> Result<Self> {
        if config.channels < 3 || !(config.stn_channels == 3 || config.stn_channels == config.channels) {
            candle_core::bail!(
                "a PointNet needs ≥ 3 input channels and an STN on xyz or on all of them, got {config:?}"
            );
        }
        let [w1, w2, w3] = config.widths;
        Ok(PointNetEncoder {
            config: config.clone(),
            stn: config.stn.then(|| Stn3d::new(vb.pp("stn"), config)).transpose()?,
            conv1: Dense::conv(vb.pp("conv1"), config.channels, w1)?,
            conv2: Dense::conv(vb.pp("conv2"), w1, w2)?,
            conv3: Dense::conv(vb.pp("conv3"), w2, w3)?,
            bn1: BatchNorm::new(vb.pp("bn1"), w1)?,
            bn2: BatchNorm::new(vb.pp("bn2"), w2)?,
            bn3: BatchNorm::new(vb.pp("bn3"), w3)?,
        })
    }

    /// Its widths.
    pub fn config(&self) -> &PointNetConfig {
        &self.config
    }

    /// Features of the clouds `points` [B, N, channels] (xyz in metres, then the extra
    /// channels); `train` selects BatchNorm's mode.
    pub fn forward_t(&self, points: &Tensor, train: bool) -> Result<PointFeatures> {
        let (_, _, c) = points.dims3()?;
        if c != self.config.channels {
            candle_core::bail!(
                "this PointNet takes {} channels per point, got {c}",
                self.config.channels
            );
        }
        let xyz = points.narrow(2, 0, 3)?.contiguous()?;
        let xyz = match &self.stn {
            Some(stn) => xyz.matmul(&stn.forward_t(&points.narrow(2, 0, self.config.stn_channels)?, train)?)?,
            None => xyz,
        };
        let x = if c > 3 {
            Tensor::cat(&[&xyz, &points.narrow(2, 3, c - 3)?], 2)?
        } else {
            xyz
        };
        let local = self.conv1.forward_bn_relu(&x, &self.bn1, train)?;
        let h = self.conv2.forward_bn_relu(&local, &self.bn2, train)?;
        Ok(PointFeatures {
            global: self.conv3.forward_bn_max(&h, &self.bn3, train, false)?,
            local,
        })
    }
}

/// Serde's default for [`PointNetConfig::stn`]: configs written before the field existed had one.
fn yes() -> bool {
    true
}
