//! A small software renderer: orthographic views, z-buffer, Lambert shading, PNG output.
//!
//! It exists so that hands and grasps can be looked at without a GPU or a viewer: three views
//! side by side of one or more meshes, each optionally coloured per vertex. Faces seen from
//! behind are drawn in magenta, so inverted triangles show up in a render.

use std::path::Path;

use crate::io::write_atomic;
use crate::{GeometryError, Mesh};

/// A view direction: the camera looks along `forward` with `up` pointing up on screen.
#[derive(Debug, Clone, Copy)]
pub struct View {
    /// Name shown in file metadata and docs.
    pub name: &'static str,
    /// Direction the camera looks, world frame (need not be unit).
    pub forward: [f32; 3],
    /// Up direction on screen, world frame (orthogonalised against `forward`).
    pub up: [f32; 3],
}

impl View {
    /// Three views that show a hand in the grasptta frame (x to the fingertips, y dorsal,
    /// z to the little finger): the back of the hand, the palm, and the thumb side.
    pub fn hand_views() -> [View; 3] {
        [
            View {
                name: "dorsal",
                forward: [0.0, -1.0, 0.0],
                up: [1.0, 0.0, 0.0],
            },
            View {
                name: "palmar",
                forward: [0.0, 1.0, 0.0],
                up: [1.0, 0.0, 0.0],
            },
            View {
                name: "radial",
                forward: [0.0, 0.0, 1.0],
                up: [1.0, 0.0, 0.0],
            },
        ]
    }

    /// Camera basis: (right, up, towards viewer), orthonormal.
    fn basis(&self) -> [[f32; 3]; 3] {
        let f = normalize(self.forward);
        let back = [-f[0], -f[1], -f[2]];
        let right = normalize(cross(self.up, back));
        let up = cross(back, right);
        [right, up, back]
    }
}

/// One mesh to draw, with an optional colour per vertex (grey when absent).
pub struct RenderItem<'a> {
    /// The mesh, metres.
    pub mesh: &'a Mesh,
    /// sRGB colour per vertex.
    pub colours: Option<&'a [[u8; 3]]>,
}

/// An RGB8 image.
pub struct Image {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB bytes, top row first.
    pub rgb: Vec<u8>,
}

impl Image {
    /// Writes the image as PNG (atomically).
    pub fn save_png(&self, path: &Path) -> Result<(), GeometryError> {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, self.width, self.height);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().map_err(|e| png_err(path, e))?;
            w.write_image_data(&self.rgb).map_err(|e| png_err(path, e))?;
        }
        write_atomic(path, &bytes)
    }

    /// The pixel at (x, y), top-left origin.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = 3 * (y * self.width + x) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }
}

fn png_err(path: &Path, e: png::EncodingError) -> GeometryError {
    GeometryError::Io {
        file: path.to_path_buf(),
        cause: std::io::Error::other(e),
    }
}

/// Colour of an object beside a hand in grasp renders.
pub const OBJECT_COLOUR: [u8; 3] = [90, 140, 220];

/// A grasp from each of `views`: the object in [`OBJECT_COLOUR`], the hand in the default skin
/// colour, panels `size`×`size`.
pub fn grasp_views(object: &Mesh, hand: &Mesh, views: &[View], size: u32) -> Image {
    let blue = vec![OBJECT_COLOUR; object.vertices.len()];
    let items = [
        RenderItem {
            mesh: object,
            colours: Some(&blue),
        },
        RenderItem {
            mesh: hand,
            colours: None,
        },
    ];
    render_views(&items, views, size)
}

/// Images of one size laid out row by row, `cols` to a row, `gap` background pixels between
/// columns; `None` when there are none or their sizes differ.
pub fn tile(images: &[Image], cols: usize, gap: u32) -> Option<Image> {
    let first = images.first()?;
    let (w, h) = (first.width, first.height);
    if cols == 0 || images.iter().any(|i| i.width != w || i.height != h) {
        return None;
    }
    let cols = cols.min(images.len()) as u32;
    let rows = (images.len() as u32).div_ceil(cols);
    let width = cols * w + (cols - 1) * gap;
    let mut rgb = BACKGROUND.repeat((width * h * rows) as usize);
    for (i, img) in images.iter().enumerate() {
        let (cx, cy) = (i as u32 % cols, i as u32 / cols);
        for y in 0..h {
            let dst = (3 * ((cy * h + y) * width + cx * (w + gap))) as usize;
            let src = (3 * y * w) as usize;
            rgb[dst..dst + 3 * w as usize].copy_from_slice(&img.rgb[src..src + 3 * w as usize]);
        }
    }
    Some(Image {
        width,
        height: h * rows,
        rgb,
    })
}

/// Background colour.
pub const BACKGROUND: [u8; 3] = [255, 255, 255];
/// Colour of faces seen from behind (inverted or inside-out triangles).
pub const BACKFACE: [u8; 3] = [255, 0, 255];
const DEFAULT_COLOUR: [u8; 3] = [200, 170, 150];

/// Renders `items` from each of `views`, side by side, each panel `size`×`size` pixels. All panels
/// share one scale (fitted to the largest projected extent), so sizes compare across views.
pub fn render_views(items: &[RenderItem], views: &[View], size: u32) -> Image {
    let (lo, hi) =
        items
            .iter()
            .map(|it| it.mesh.bounds())
            .fold(([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]), |(a, b), (l, h)| {
                (
                    [a[0].min(l[0]), a[1].min(l[1]), a[2].min(l[2])],
                    [b[0].max(h[0]), b[1].max(h[1]), b[2].max(h[2])],
                )
            });
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
    let diag = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt();
    let scale = 0.92 * size as f32 / diag.max(1e-9);
    let width = size * views.len() as u32;
    let mut image = Image {
        width,
        height: size,
        rgb: BACKGROUND.repeat((width * size) as usize),
    };
    let mut depth = vec![f32::NEG_INFINITY; (width * size) as usize];
    for (panel, view) in views.iter().enumerate() {
        let [right, up, back] = view.basis();
        let x0 = (panel as u32 * size) as f32 + size as f32 / 2.0;
        let y0 = size as f32 / 2.0;
        for item in items {
            let screen: Vec<[f32; 3]> = item
                .mesh
                .vertices
                .iter()
                .map(|v| {
                    let d = [v[0] - centre[0], v[1] - centre[1], v[2] - centre[2]];
                    [x0 + scale * dot(d, right), y0 - scale * dot(d, up), dot(d, back)]
                })
                .collect();
            for t in &item.mesh.triangles {
                let [ia, ib, ic] = t.map(|i| i as usize);
                let (a, b, c) = (screen[ia], screen[ib], screen[ic]);
                let world = t.map(|i| item.mesh.vertices[i as usize]);
                let n = normalize(cross(sub(world[1], world[0]), sub(world[2], world[0])));
                let facing = dot(n, back);
                let shade = 0.25 + 0.75 * facing.abs();
                let colour = |k: usize| item.colours.map(|c| c[k]).unwrap_or(DEFAULT_COLOUR);
                let cols = [colour(ia), colour(ib), colour(ic)];
                rasterise(&mut image, &mut depth, (panel as u32 * size, size), [a, b, c], |w| {
                    if facing < 0.0 {
                        // Screen y points down, so a front face is clockwise on screen; the
                        // sign test above uses the world normal, which is what matters.
                        return BACKFACE.map(|c| (c as f32 * shade) as u8);
                    }
                    let mut out = [0u8; 3];
                    for k in 0..3 {
                        let v = w[0] * cols[0][k] as f32 + w[1] * cols[1][k] as f32 + w[2] * cols[2][k] as f32;
                        out[k] = (v * shade).clamp(0.0, 255.0) as u8;
                    }
                    out
                });
            }
        }
    }
    image
}

/// Fills one triangle in panel `[x_start, x_start + size)`, keeping the nearest fragment.
fn rasterise(
    image: &mut Image,
    depth: &mut [f32],
    (x_start, size): (u32, u32),
    [a, b, c]: [[f32; 3]; 3],
    colour: impl Fn([f32; 3]) -> [u8; 3],
) {
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let xmin = a[0].min(b[0]).min(c[0]).floor().max(x_start as f32) as u32;
    let xmax = a[0].max(b[0]).max(c[0]).ceil().min((x_start + size - 1) as f32) as u32;
    let ymin = a[1].min(b[1]).min(c[1]).floor().max(0.0) as u32;
    let ymax = a[1].max(b[1]).max(c[1]).ceil().min((size - 1) as f32) as u32;
    for y in ymin..=ymax {
        for x in xmin..=xmax {
            let p = [x as f32 + 0.5, y as f32 + 0.5];
            let w0 = ((b[0] - p[0]) * (c[1] - p[1]) - (b[1] - p[1]) * (c[0] - p[0])) / area;
            let w1 = ((c[0] - p[0]) * (a[1] - p[1]) - (c[1] - p[1]) * (a[0] - p[0])) / area;
            let w2 = 1.0 - w0 - w1;
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let z = w0 * a[2] + w1 * b[2] + w2 * c[2];
            let i = (y * image.width + x) as usize;
            if z > depth[i] {
                depth[i] = z;
                image.rgb[3 * i..3 * i + 3].copy_from_slice(&colour([w0, w1, w2]));
            }
        }
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(a: [f32; 3]) -> [f32; 3] {
    let n = dot(a, a).sqrt().max(1e-20);
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_sit_row_by_row_with_the_gap_between_columns() {
        let solid = |c: u8| Image {
            width: 2,
            height: 1,
            rgb: vec![c; 6],
        };
        let sheet = tile(&[solid(10), solid(20), solid(30)], 2, 1).unwrap();
        assert_eq!((sheet.width, sheet.height), (5, 2));
        let row = |y: u32| (0..5).map(|x| sheet.pixel(x, y)[0]).collect::<Vec<_>>();
        assert_eq!(row(0), [10, 10, 255, 20, 20]);
        assert_eq!(row(1), [30, 30, 255, 255, 255]);
        assert!(tile(
            &[
                solid(1),
                Image {
                    width: 1,
                    height: 1,
                    rgb: vec![0; 3]
                }
            ],
            2,
            0
        )
        .is_none());
        assert!(tile(&[], 2, 0).is_none());
    }

    /// A 64-pixel render looking down −z.
    fn front_view(mesh: &Mesh) -> Image {
        let view = View {
            name: "front",
            forward: [0.0, 0.0, -1.0],
            up: [0.0, 1.0, 0.0],
        };
        render_views(&[RenderItem { mesh, colours: None }], &[view], 64)
    }

    #[test]
    fn cube_covers_the_centre_and_leaves_corners_blank() {
        let cube = crate::io::tests::cube_mesh();
        let img = front_view(&cube);
        assert_ne!(img.pixel(32, 32), BACKGROUND);
        assert_eq!(img.pixel(1, 1), BACKGROUND);
        // Seen head-on, the front face is lit fully: no back faces anywhere on a closed cube.
        assert_ne!(img.pixel(32, 32), BACKFACE);
    }

    #[test]
    fn inverted_cube_shows_backfaces() {
        let mut cube = crate::io::tests::cube_mesh();
        for t in &mut cube.triangles {
            t.swap(1, 2);
        }
        let img = front_view(&cube);
        assert_eq!(img.pixel(32, 32), BACKFACE);
    }
}
