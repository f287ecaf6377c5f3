//! Report formats: per-grasp CSV, the paper's Table 1 (Markdown or CSV, one column per set of
//! grasps) and its Fig. 9 (penetration volume against simulation displacement, PNG).

use std::fmt::Write as _;
use std::path::Path;

use grasptta_geometry::render::Image;
use grasptta_geometry::GeometryError;
use plotters::prelude::*;

use crate::summary::Summary;
use crate::GraspMetrics;

/// Per-grasp CSV columns: the JSON field names, with the volume split in two and the finger
/// names joined by `;`.
const GRASP_COLUMNS: [&str; 12] = [
    "grasp",
    "penetration_depth_cm",
    "penetration_volume_surface_cm3",
    "penetration_volume_solid_cm3",
    "simulation_displacement_cm",
    "simulation_disputed",
    "contact",
    "object_contact_pct",
    "hand_contact_pct",
    "fingers_in_contact",
    "fingers",
    "cmap_score",
];

/// Quotes a CSV field when it needs it (RFC 4180).
fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// One row per grasp, named by `name`; empty cells for finger counts of non-hand meshes.
pub fn grasps_csv(grasps: &[(String, GraspMetrics)]) -> String {
    let mut out = GRASP_COLUMNS.join(",") + "\n";
    for (name, m) in grasps {
        let cells = [
            csv_field(name),
            m.penetration_depth_cm.to_string(),
            m.penetration_volume_cm3.surface.to_string(),
            m.penetration_volume_cm3.solid.to_string(),
            m.simulation_displacement_cm.to_string(),
            m.simulation_disputed.to_string(),
            m.contact.to_string(),
            m.object_contact_pct.to_string(),
            m.hand_contact_pct.to_string(),
            m.fingers_in_contact.map(|n| n.to_string()).unwrap_or_default(),
            csv_field(&m.fingers.as_ref().map(|f| f.join(";")).unwrap_or_default()),
            m.cmap_score.to_string(),
        ];
        out += &(cells.join(",") + "\n");
    }
    out
}

/// (group, metric, the cell of a set): one row of Table 1.
type Table1Row = (&'static str, &'static str, fn(&Summary) -> Option<String>);

/// The rows of Table 1. The paper's "Variance" row holds standard deviations (its values are in
/// cm and printed ±), so that is what it gets here. `Volume, solid` is ours, after the
/// reference's surface-voxel volume; the perceptual score needs people rating renders
/// (`grasptta hand render`), so its cells are empty. The diversity rows come from later work
/// (k-means on joints, see [`crate::diversity`]); empty for sets without a hand's topology.
fn table1_rows() -> Vec<Table1Row> {
    vec![
        ("Penetration", "Depth (cm) ↓", |s| {
            Some(format!("{:.2}", s.penetration_depth_cm.mean))
        }),
        ("", "Volume (cm³) ↓", |s| {
            Some(format!("{:.2}", s.penetration_volume_surface_cm3.mean))
        }),
        ("", "Volume, solid (cm³) ↓", |s| {
            Some(format!("{:.2}", s.penetration_volume_solid_cm3.mean))
        }),
        ("Grasp Displace.", "Mean (cm) ↓", |s| {
            Some(format!("{:.2}", s.simulation_displacement_cm.mean))
        }),
        ("", "Variance (cm) ↓", |s| {
            Some(format!("± {:.2}", s.simulation_displacement_cm.std))
        }),
        ("Perceptual Score", "{1, ..., 5} ↑", |_| None),
        ("Contact", "Ratio (%) ↑", |s| {
            Some(format!("{:.2}", s.contact_ratio_pct))
        }),
        ("Diversity", "Entropy ↑", |s| {
            s.diversity.as_ref().map(|d| format!("{:.2}", d.entropy))
        }),
        ("", "Cluster size (cm) ↑", |s| {
            s.diversity.as_ref().map(|d| format!("{:.2}", d.cluster_size_cm))
        }),
    ]
}

/// Table 1 as Markdown: one column per `(label, summary)`.
pub fn table1_markdown(columns: &[(String, Summary)]) -> String {
    let mut out = String::from("| | |");
    for (label, _) in columns {
        let _ = write!(out, " {label} |");
    }
    out += "\n|---|---|";
    out += &"---|".repeat(columns.len());
    out += "\n";
    for (group, metric, value) in table1_rows() {
        let _ = write!(out, "| {group} | {metric} |");
        for (_, s) in columns {
            let _ = write!(out, " {} |", value(s).unwrap_or_else(|| "–".into()));
        }
        out += "\n";
    }
    let _ = write!(out, "| | Grasps |");
    for (_, s) in columns {
        let _ = write!(out, " {} |", s.grasps);
    }
    out + "\n"
}

/// The paper's Table 4 as Markdown: one row per `(method, summary)`, its columns (penetration
/// depth and surface volume, displacement mean ± standard deviation, contact ratio, object and
/// hand vertices in contact, fingers, CMap score), then our solid volume and the grasp count.
pub fn table4_markdown(rows: &[(String, Summary)]) -> String {
    let mut out = format!(
        "{TABLE4_HEADER} Grasps |\n|---|{}---|\n",
        "---|".repeat(TABLE4_COLUMNS.len())
    );
    for (label, s) in rows {
        let fingers = s
            .fingers_in_contact
            .map_or("–".to_string(), |f| format!("{:.2}", f.mean));
        let _ = writeln!(
            out,
            "| {label} | {:.2} | {:.2} | {:.2} ± {:.2} | {:.2} | {:.2} | {:.2} | {fingers} | {:.2} | {:.2} | {} |",
            s.penetration_depth_cm.mean,
            s.penetration_volume_surface_cm3.mean,
            s.simulation_displacement_cm.mean,
            s.simulation_displacement_cm.std,
            s.contact_ratio_pct,
            s.object_contact_pct.mean,
            s.hand_contact_pct.mean,
            s.cmap_score.mean,
            s.penetration_volume_solid_cm3.mean,
            s.grasps
        );
    }
    out
}

/// The header cells of Table 4's columns ([`TABLE4_COLUMNS`], in order) after the row label.
const TABLE4_HEADER: &str = "| | Depth (cm) ↓ | Volume (cm³) ↓ | Displacement (cm) ↓ | Contact ratio (%) ↑ | \
     Obj verts (%) ↑ | Hand verts (%) ↑ | # Finger ↑ | CMap ↑ | Volume, solid (cm³) ↓ |";

/// A column's name (the JSON field of [`Summary`]) and its value in a summary (None: not
/// measured, e.g. fingers without a hand model's topology).
pub type Table4Column = (&'static str, fn(&Summary) -> Option<f64>);

/// The columns of Table 4 that are a mean over grasps, in its order.
pub const TABLE4_COLUMNS: [Table4Column; 9] = [
    ("penetration_depth_cm", |s| Some(s.penetration_depth_cm.mean)),
    ("penetration_volume_surface_cm3", |s| {
        Some(s.penetration_volume_surface_cm3.mean)
    }),
    ("simulation_displacement_cm", |s| {
        Some(s.simulation_displacement_cm.mean)
    }),
    ("contact_ratio_pct", |s| Some(s.contact_ratio_pct)),
    ("object_contact_pct", |s| Some(s.object_contact_pct.mean)),
    ("hand_contact_pct", |s| Some(s.hand_contact_pct.mean)),
    ("fingers_in_contact", |s| s.fingers_in_contact.map(|f| f.mean)),
    ("cmap_score", |s| Some(s.cmap_score.mean)),
    ("penetration_volume_solid_cm3", |s| {
        Some(s.penetration_volume_solid_cm3.mean)
    }),
];

/// One row of Table 4 over several seeds: per column of [`TABLE4_COLUMNS`], each seed's value
/// and their mean ± its standard error (the seeds' sample standard deviation / √seeds).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SeedRow {
    /// The row's label ("w/o TTA", "TTA-offline", …).
    pub label: String,
    /// The columns of [`TABLE4_COLUMNS`] that every seed measured, in its order.
    pub columns: Vec<SeedColumn>,
}

/// A column of a [`SeedRow`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SeedColumn {
    /// Its name in [`TABLE4_COLUMNS`] (the JSON field name of [`Summary`]).
    pub name: String,
    /// One value per seed, in seed order.
    pub per_seed: Vec<f64>,
    /// Their mean.
    pub mean: f64,
    /// The standard error of that mean (0 for one seed).
    pub standard_error: f64,
}

/// Table 4's rows over the seeds' runs `runs` (one table per seed, as `table4` writes them).
/// Every run must have the same rows in the same order.
pub fn table4_over_seeds(runs: &[Vec<(String, Summary)>]) -> Result<Vec<SeedRow>, String> {
    let first = runs.first().ok_or("no runs")?;
    let labels: Vec<&String> = first.iter().map(|(l, _)| l).collect();
    for (i, run) in runs.iter().enumerate() {
        if run.iter().map(|(l, _)| l).collect::<Vec<_>>() != labels {
            return Err(format!("run {i} has other rows than the first"));
        }
    }
    Ok(labels
        .iter()
        .enumerate()
        .map(|(r, label)| SeedRow {
            label: label.to_string(),
            columns: TABLE4_COLUMNS
                .iter()
                .filter_map(|(name, of)| {
                    let per_seed: Vec<f64> = runs.iter().map(|run| of(&run[r].1)).collect::<Option<_>>()?;
                    let stat = crate::summary::Stat::of(&per_seed)?;
                    Some(SeedColumn {
                        name: name.to_string(),
                        mean: stat.mean,
                        standard_error: stat.std / (per_seed.len() as f64).sqrt(),
                        per_seed,
                    })
                })
                .collect(),
        })
        .collect())
}

/// Table 4 over seeds as Markdown: each cell "mean ± standard error" over the seeds.
pub fn table4_seeds_markdown(rows: &[SeedRow], seeds: usize) -> String {
    let mut out = format!(
        "Mean over {seeds} seeds ± its standard error.\n\n{TABLE4_HEADER}\n|---|{}\n",
        "---|".repeat(TABLE4_COLUMNS.len())
    );
    for row in rows {
        let _ = write!(out, "| {} |", row.label);
        for (name, _) in TABLE4_COLUMNS {
            match row.columns.iter().find(|c| c.name == name) {
                Some(c) => {
                    let _ = write!(out, " {:.2} ± {:.2} |", c.mean, c.standard_error);
                }
                None => out.push_str(" – |"),
            }
        }
        out.push('\n');
    }
    out
}

/// Table 1 as CSV: a `metric` column, then one column per `(label, summary)`.
pub fn table1_csv(columns: &[(String, Summary)]) -> String {
    let mut out = String::from("metric");
    for (label, _) in columns {
        out += &format!(",{}", csv_field(label));
    }
    out += "\n";
    let mut current = "";
    for (group, metric, value) in table1_rows() {
        if !group.is_empty() {
            current = group;
        }
        out += &csv_field(&format!("{current}: {metric}"));
        for (_, s) in columns {
            out += &format!(",{}", value(s).unwrap_or_default());
        }
        out += "\n";
    }
    out += "Grasps";
    for (_, s) in columns {
        out += &format!(",{}", s.grasps);
    }
    out + "\n"
}

/// One set of grasps in the scatter plot: its label and (surface penetration volume cm³,
/// simulation displacement cm) per grasp.
pub struct ScatterSet {
    /// Legend label.
    pub label: String,
    /// (volume, displacement) per grasp.
    pub points: Vec<(f64, f64)>,
}

/// Colours of the sets, in order (repeated after twelve).
pub const SET_COLOURS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
    RGBColor(127, 127, 127),
    RGBColor(0, 0, 128),
    RGBColor(128, 128, 0),
];

/// Registers the bundled font with plotters once (Hack, MIT + Bitstream Vera licence, shipped
/// by the `epaint_default_fonts` crate): plotters has no font of its own.
fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // Registration fails only on an invalid font file, which this one is not.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, epaint_default_fonts::HACK_REGULAR);
    });
}

/// A drawing error as text.
fn draw_error<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> String {
    format!("cannot draw the plot: {e}")
}

/// A white `width` × `height` canvas (the bundled font registered) on which `draw` paints.
fn plot_image(
    width: u32,
    height: u32,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<Image, String> {
    register_font();
    let mut rgb = vec![255u8; 3 * (width * height) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        draw(&root)?;
        root.present().map_err(draw_error)?;
    }
    Ok(Image { width, height, rgb })
}

/// The legend both plots use: upper right, on translucent white with a black border.
fn draw_legend<'a, CT: CoordTranslate>(chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>) -> Result<(), String> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 15))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(draw_error)
}

/// A drawn plot written to `path` as PNG.
fn save_plot(path: &Path, image: Result<Image, String>) -> Result<(), GeometryError> {
    image
        .map_err(|reason| GeometryError::Invalid {
            file: Some(path.to_path_buf()),
            reason,
        })?
        .save_png(path)
}

/// The paper's Fig. 9 for `sets`: each grasp a small dot, each set's mean a large disc, axes
/// from 0 (closer to the origin is better). `width` × `height` pixels.
pub fn scatter_image(sets: &[ScatterSet], width: u32, height: u32) -> Result<Image, String> {
    plot_image(width, height, |root| {
        let all = || sets.iter().flat_map(|s| s.points.iter());
        let x_max = all().map(|p| p.0).fold(0.0, f64::max).max(1e-3) * 1.08;
        // Headroom above the data for the legend in the upper right corner.
        let y_max = all().map(|p| p.1).fold(0.0, f64::max).max(1e-3) * (1.15 + 0.08 * sets.len() as f64);
        let mut chart = ChartBuilder::on(root)
            .caption(
                "Penetration volume against displacement",
                ("sans-serif", (width / 40).clamp(10, 22)),
            )
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..x_max, 0.0..y_max)
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc("Penetration volume, surface voxels (cm³)")
            .y_desc("Simulation displacement (cm)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(draw_error)?;
        for (i, set) in sets.iter().enumerate() {
            let colour = SET_COLOURS[i % SET_COLOURS.len()];
            chart
                .draw_series(set.points.iter().map(|&p| Circle::new(p, 3, colour.mix(0.45).filled())))
                .map_err(draw_error)?;
            if set.points.is_empty() {
                continue;
            }
            let n = set.points.len() as f64;
            let mean = (
                set.points.iter().map(|p| p.0).sum::<f64>() / n,
                set.points.iter().map(|p| p.1).sum::<f64>() / n,
            );
            chart
                .draw_series([Circle::new(mean, 9, colour.filled())])
                .map_err(draw_error)?
                .label(format!("{} (mean of {})", set.label, set.points.len()))
                .legend(move |(x, y)| Circle::new((x + 8, y), 6, colour.filled()));
        }
        draw_legend(&mut chart)
    })
}

/// [`scatter_image`] at 900 × 650, written to `path` as PNG.
pub fn write_scatter_png(path: &Path, sets: &[ScatterSet]) -> Result<(), GeometryError> {
    save_plot(path, scatter_image(sets, 900, 650))
}

/// The axes of [`curves_image`].
#[derive(Debug, Clone)]
pub struct CurveAxes<'a> {
    /// The x axis's label.
    pub x_label: &'a str,
    /// The y axis's label.
    pub y_label: &'a str,
    /// The least ratio of the y axis's top to its lowest value (10: at least a decade).
    pub min_span: f64,
}

/// One curve of [`curves_image`]: a label and (x, y) points.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// (x, y) points.
    pub points: Vec<(f64, f64)>,
}

/// Curves (e.g. the training and validation loss per epoch) on a log-scale y axis, `width` ×
/// `height` pixels. Non-positive values are left out (a log axis cannot show them).
pub fn curves_image(title: &str, axes: &CurveAxes, curves: &[Curve], width: u32, height: u32) -> Result<Image, String> {
    plot_image(width, height, |root| {
        let all = || {
            curves
                .iter()
                .flat_map(|c| c.points.iter())
                .filter(|p| p.1 > 0.0 && p.1.is_finite())
        };
        let x_min = Some(all().map(|p| p.0).fold(f64::INFINITY, f64::min))
            .filter(|x| x.is_finite())
            .unwrap_or(0.0);
        let x_max = all().map(|p| p.0).fold(x_min + 1.0, f64::max);
        let y_min = Some(all().map(|p| p.1).fold(f64::INFINITY, f64::min))
            .filter(|v| v.is_finite())
            .unwrap_or(1.0);
        let y_max = all().map(|p| p.1).fold(0.0, f64::max).max(y_min * axes.min_span);
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", (width / 40).clamp(10, 22)))
            .margin(16)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(
                x_min..x_max,
                (y_min * 0.8..y_max * 1.25)
                    .log_scale()
                    .with_key_points(log_ticks(y_min * 0.8, y_max * 1.25)),
            )
            .map_err(draw_error)?;
        chart
            .configure_mesh()
            .x_desc(axes.x_label)
            .y_desc(axes.y_label)
            .y_label_formatter(&|v| {
                let a = v.abs();
                if a >= 100.0 {
                    format!("{v:.0}")
                } else if a >= 1.0 {
                    format!("{v:.1}")
                } else {
                    format!("{v:.3}")
                }
            })
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(draw_error)?;
        for (i, c) in curves.iter().enumerate() {
            let colour = SET_COLOURS[i % SET_COLOURS.len()];
            let pts: Vec<(f64, f64)> = c
                .points
                .iter()
                .copied()
                .filter(|p| p.1 > 0.0 && p.1.is_finite())
                .collect();
            chart
                .draw_series(LineSeries::new(pts.clone(), colour.stroke_width(2)))
                .map_err(draw_error)?
                .label(c.label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 3, colour.filled())))
                .map_err(draw_error)?;
        }
        draw_legend(&mut chart)
    })
}

/// Tick values for a log axis from `lo` to `hi` (both positive): 1, 2 and 5 times the powers
/// of ten over a decade or more, evenly spaced round values over less (plotters' own ticks
/// leave a narrow log axis with one label or none).
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let (first, last) = (lo.log10().floor() as i32, hi.log10().floor() as i32);
    if hi / lo >= 10.0 {
        return (first..=last)
            .flat_map(|e| [1.0, 2.0, 5.0].map(|m| m * 10f64.powi(e)))
            .filter(|v| (lo..=hi).contains(v))
            .collect();
    }
    // The smallest of 1, 2, 5 × 10^e that splits the range into at most eight steps.
    let raw = (hi - lo) / 8.0;
    let e = raw.log10().floor() as i32;
    let step = [1.0, 2.0, 5.0, 10.0]
        .map(|m| m * 10f64.powi(e))
        .into_iter()
        .find(|&v| v >= raw)
        .unwrap_or(10f64.powi(e + 1));
    let (k0, k1) = ((lo / step).ceil() as i64, (hi / step + 1e-9).floor() as i64);
    (k0..=k1).map(|k| k as f64 * step).collect()
}

/// [`curves_image`] at 900 × 600, written to `path` as PNG.
pub fn write_curves_png(path: &Path, title: &str, axes: &CurveAxes, curves: &[Curve]) -> Result<(), GeometryError> {
    save_plot(path, curves_image(title, axes, curves, 900, 600))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::summary::summarize;
    use crate::PenetrationVolume;

    fn grasp(depth: f64, surface: f64, displacement: f64, contact: bool) -> GraspMetrics {
        GraspMetrics {
            penetration_depth_cm: depth,
            penetration_volume_cm3: PenetrationVolume {
                surface,
                solid: surface / 2.0,
            },
            simulation_displacement_cm: displacement,
            simulation_disputed: false,
            contact,
            object_contact_pct: 10.0,
            hand_contact_pct: 5.0,
            fingers_in_contact: Some(2),
            fingers: Some(vec!["index".into(), "thumb".into()]),
            cmap_score: 20.0,
        }
    }

    #[test]
    fn table1_holds_each_sets_means_and_std() {
        // Set A: displacements 1, 2, 6 → mean 3, sample std √7; B: one grasp without contact.
        let a = [
            grasp(0.1, 2.0, 1.0, true),
            grasp(0.3, 4.0, 2.0, true),
            grasp(0.5, 9.0, 6.0, false),
        ];
        let b = [grasp(0.0, 0.0, 10.72, false)];
        let columns = vec![
            ("A".to_string(), summarize(&a, &[]).unwrap()),
            ("B, free fall".to_string(), summarize(&b, &[]).unwrap()),
        ];
        let md = table1_markdown(&columns);
        let row = |name: &str| -> Vec<String> {
            let line = md
                .lines()
                .find(|l| l.contains(name))
                .unwrap_or_else(|| panic!("{name} in\n{md}"));
            line.split('|')
                .skip(3)
                .map(|c| c.trim().to_string())
                .filter(|c| !c.is_empty())
                .collect()
        };
        assert_eq!(row("Depth"), ["0.30", "0.00"]);
        assert_eq!(row("Volume (cm³)"), ["5.00", "0.00"]);
        assert_eq!(row("Volume, solid"), ["2.50", "0.00"]);
        assert_eq!(row("Mean (cm)"), ["3.00", "10.72"]);
        assert_eq!(row("Variance"), [format!("± {:.2}", 7f64.sqrt()), "± 0.00".into()]);
        assert_eq!(row("Perceptual"), ["–", "–"]);
        assert_eq!(row("Ratio"), ["66.67", "0.00"]);
        assert_eq!(row("Grasps"), ["3", "1"]);

        let csv = table1_csv(&columns);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], "metric,A,\"B, free fall\"");
        assert_eq!(lines[1], "Penetration: Depth (cm) ↓,0.30,0.00");
        assert_eq!(lines[2], "Penetration: Volume (cm³) ↓,5.00,0.00");
        assert!(lines.contains(&"\"Perceptual Score: {1, ..., 5} ↑\",,"), "{csv}");
        assert!(lines.contains(&"Diversity: Entropy ↑,,"), "{csv}");
        assert_eq!(lines.len(), 11);
    }

    #[test]
    fn table4_has_a_row_per_method_with_the_papers_columns() {
        // Displacements 1, 2, 6: mean 3, sample std √7; one grasp of three without contact.
        let a = [
            grasp(0.1, 2.0, 1.0, true),
            grasp(0.3, 4.0, 2.0, true),
            grasp(0.5, 9.0, 6.0, false),
        ];
        let rows = vec![("w/o TTA".to_string(), summarize(&a, &[]).unwrap())];
        let md = table4_markdown(&rows);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 3, "{md}");
        let header: Vec<&str> = lines[0].split('|').map(str::trim).collect();
        assert_eq!(header[2..5], ["Depth (cm) ↓", "Volume (cm³) ↓", "Displacement (cm) ↓"]);
        let cells: Vec<&str> = lines[2].split('|').map(str::trim).collect();
        assert_eq!(cells.len(), header.len());
        assert_eq!(
            cells[1..6],
            [
                "w/o TTA",
                "0.30",
                "5.00",
                &format!("3.00 ± {:.2}", 7f64.sqrt()),
                "66.67"
            ]
        );
        assert_eq!(cells[cells.len() - 2], "3");
    }

    #[test]
    fn grasp_csv_has_a_row_per_grasp_with_the_json_values() {
        let g = grasp(0.25, 3.5, 1.5, true);
        let csv = grasps_csv(&[("a,b.obj".into(), g.clone()), ("c.obj".into(), g)]);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0].split(',').count(), GRASP_COLUMNS.len());
        assert_eq!(
            lines[1],
            "\"a,b.obj\",0.25,3.5,1.75,1.5,false,true,10,5,2,index;thumb,20"
        );
    }

    #[test]
    fn log_ticks_are_round_values_inside_the_range() {
        let near = |got: Vec<f64>, want: &[f64]| {
            got.len() == want.len() && got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-9 * w)
        };
        let wide = log_ticks(0.03, 7.0);
        assert!(near(wide.clone(), &[0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0]), "{wide:?}");
        let narrow = log_ticks(0.8, 1.3);
        assert!(near(narrow.clone(), &[0.8, 0.9, 1.0, 1.1, 1.2, 1.3]), "{narrow:?}");
    }

    #[test]
    fn the_scatter_plot_draws_every_set_in_its_colour() {
        let sets = vec![
            ScatterSet {
                label: "ours".into(),
                points: vec![(1.0, 2.0), (3.0, 1.0)],
            },
            ScatterSet {
                label: "ground truth".into(),
                points: vec![(2.0, 4.0)],
            },
        ];
        let image = scatter_image(&sets, 900, 650).unwrap();
        assert_eq!(image.rgb.len(), 900 * 650 * 3);
        let count = |c: RGBColor| image.rgb.chunks(3).filter(|p| p == &[c.0, c.1, c.2]).count();
        // Each mean is a filled disc of radius 9 (≈ 250 pixels) in the set's full colour, and
        // the legend's marker another of radius 6.
        assert!(count(SET_COLOURS[0]) > 300, "{}", count(SET_COLOURS[0]));
        assert!(count(SET_COLOURS[1]) > 300, "{}", count(SET_COLOURS[1]));
        assert_eq!(count(SET_COLOURS[2]), 0);
        // The axis text is drawn (dark pixels left of the plot area).
        let dark = (0..650)
            .flat_map(|y| (0..40).map(move |x| (x, y)))
            .filter(|&(x, y)| image.pixel(x, y).iter().all(|&c| c < 100))
            .count();
        assert!(dark > 20, "{dark}");
    }
}
