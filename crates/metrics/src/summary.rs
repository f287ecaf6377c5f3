//! Mean ± standard deviation of every metric over a set of grasps, and their diversity.

use crate::diversity::{diversity, Diversity, DEFAULT_K};
use crate::GraspMetrics;

/// Mean and (sample) standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Stat {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation (0 for a single value).
    pub std: f64,
}

impl Stat {
    /// Of `values` (None when empty).
    pub fn of(values: &[f64]) -> Option<Stat> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = if values.len() > 1 {
            values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)
        } else {
            0.0
        };
        Some(Stat { mean, std: var.sqrt() })
    }
}

/// The summary row of a set of grasps (paper Table 1's columns and the rest).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Number of grasps.
    pub grasps: usize,
    /// Penetration depth, cm.
    pub penetration_depth_cm: Stat,
    /// Surface penetration volume, cm³.
    pub penetration_volume_surface_cm3: Stat,
    /// Solid penetration volume, cm³.
    pub penetration_volume_solid_cm3: Stat,
    /// Simulation displacement, cm.
    pub simulation_displacement_cm: Stat,
    /// Grasps in contact, %.
    pub contact_ratio_pct: f64,
    /// Object points in contact, %.
    pub object_contact_pct: Stat,
    /// Hand vertices in contact, %.
    pub hand_contact_pct: Stat,
    /// Fingers in contact (grasps with a hand model's topology only).
    pub fingers_in_contact: Option<Stat>,
    /// CMap score.
    pub cmap_score: Stat,
    /// Diversity of the grasps' joints (two grasps or more with a hand model's topology).
    #[serde(default)]
    pub diversity: Option<Diversity>,
}

/// Summarises `grasps` (None when empty). `joints` are the 21 joints (metres) of those grasps
/// that have them (see `ManoModel::joints_of`): with two or more, the diversity is computed
/// (k-means with k = 20 or fewer, seed 0).
pub fn summarize(grasps: &[GraspMetrics], joints: &[Vec<[f32; 3]>]) -> Option<Summary> {
    let stat = |f: &dyn Fn(&GraspMetrics) -> f64| Stat::of(&grasps.iter().map(f).collect::<Vec<_>>());
    let fingers: Vec<f64> = grasps
        .iter()
        .filter_map(|g| g.fingers_in_contact.map(|n| n as f64))
        .collect();
    Some(Summary {
        grasps: grasps.len(),
        penetration_depth_cm: stat(&|g| g.penetration_depth_cm)?,
        penetration_volume_surface_cm3: stat(&|g| g.penetration_volume_cm3.surface)?,
        penetration_volume_solid_cm3: stat(&|g| g.penetration_volume_cm3.solid)?,
        simulation_displacement_cm: stat(&|g| g.simulation_displacement_cm)?,
        contact_ratio_pct: 100.0 * grasps.iter().filter(|g| g.contact).count() as f64 / grasps.len() as f64,
        object_contact_pct: stat(&|g| g.object_contact_pct)?,
        hand_contact_pct: stat(&|g| g.hand_contact_pct)?,
        fingers_in_contact: Stat::of(&fingers),
        cmap_score: stat(&|g| g.cmap_score)?,
        diversity: (joints.len() >= 2).then(|| diversity(joints, DEFAULT_K, 0)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::PenetrationVolume;

    fn grasp(depth: f64, contact: bool) -> GraspMetrics {
        GraspMetrics {
            penetration_depth_cm: depth,
            penetration_volume_cm3: PenetrationVolume {
                surface: depth,
                solid: 2.0 * depth,
            },
            simulation_displacement_cm: 1.0,
            simulation_disputed: false,
            contact,
            object_contact_pct: 0.0,
            hand_contact_pct: 0.0,
            fingers_in_contact: None,
            fingers: None,
            cmap_score: 0.0,
        }
    }

    #[test]
    fn means_and_standard_deviations() {
        let s = summarize(&[grasp(1.0, true), grasp(2.0, true), grasp(6.0, false)], &[]).unwrap();
        assert_eq!(s.grasps, 3);
        assert!((s.penetration_depth_cm.mean - 3.0).abs() < 1e-12);
        // Sample variance of (1, 2, 6): ((−2)² + (−1)² + 3²) / 2 = 7.
        assert!((s.penetration_depth_cm.std - 7f64.sqrt()).abs() < 1e-12);
        assert!((s.penetration_volume_solid_cm3.mean - 6.0).abs() < 1e-12);
        assert_eq!(s.simulation_displacement_cm.std, 0.0);
        assert!((s.contact_ratio_pct - 200.0 / 3.0).abs() < 1e-12);
        assert!(s.fingers_in_contact.is_none());
        assert!(s.diversity.is_none());
        assert!(summarize(&[], &[]).is_none());
        // Two grasps' joints 1 cm apart everywhere: two clusters of one, entropy ln 2, size 0.
        let a = vec![[0.0f32; 3]; 21];
        let b = vec![[0.01f32, 0.0, 0.0]; 21];
        let d = summarize(&[grasp(1.0, true), grasp(1.0, true)], &[a, b])
            .unwrap()
            .diversity
            .unwrap();
        assert_eq!(d.k, 2);
        assert!(
            (d.entropy - 2f64.ln()).abs() < 1e-9 && d.cluster_size_cm.abs() < 1e-9,
            "{d:?}"
        );
    }
}
