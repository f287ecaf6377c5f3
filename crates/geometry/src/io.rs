//! Reading and writing meshes: OBJ (our own reader), PLY (ply-rs), STL (stl_io) and OFF (our
//! own reader) in; OBJ and binary PLY out, both with optional per-vertex colours. Writes are
//! atomic (temporary file, then rename).

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{GeometryError, Mesh};

const READ_FORMATS: &str = ".obj, .ply, .stl, .off";

/// An sRGB colour per vertex, for contact maps and region displays.
pub type VertexColours = [Vec<[u8; 3]>];

fn ext(path: &Path) -> String {
    path.extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase()
}

fn parse_err(path: &Path, reason: impl ToString) -> GeometryError {
    GeometryError::Parse {
        file: path.to_path_buf(),
        reason: reason.to_string(),
    }
}

fn io_err(path: &Path) -> impl Fn(std::io::Error) -> GeometryError + '_ {
    move |cause| GeometryError::Io {
        file: path.to_path_buf(),
        cause,
    }
}

/// Reads a mesh, choosing the format by extension; the result is validated with the file named
/// in any error.
pub fn read_mesh(path: &Path) -> Result<Mesh, GeometryError> {
    let mesh = match ext(path).as_str() {
        "obj" => read_obj(path)?,
        "ply" => read_ply(path)?,
        "stl" => read_stl(path)?,
        "off" => read_off(path)?,
        _ => {
            return Err(GeometryError::UnsupportedFormat {
                file: path.to_path_buf(),
                expected: READ_FORMATS,
            })
        }
    };
    mesh.validate().map_err(|reason| GeometryError::Invalid {
        file: Some(path.to_path_buf()),
        reason,
    })?;
    Ok(mesh)
}

/// OBJ reader of our own: tobj renumbers vertices in order of first use, which would scramble a
/// hand mesh's vertex ids. This keeps file order; it reads `v` and `f` records (polygons are
/// fan-triangulated, `v/vt/vn` and negative indices accepted) and ignores the rest.
fn read_obj(path: &Path) -> Result<Mesh, GeometryError> {
    let text = std::fs::read(path).map_err(io_err(path))?;
    let text = String::from_utf8_lossy(&text);
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        let at = |what: &str| parse_err(path, format!("line {}: {what}", line_no + 1));
        match it.next() {
            Some("v") => {
                let mut p = [0f32; 3];
                for c in &mut p {
                    *c = it
                        .next()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| at("a vertex needs three numbers"))?;
                }
                vertices.push(p);
            }
            Some("f") => {
                let n = vertices.len() as i64;
                let idx = it
                    .map(|tok| {
                        let i: i64 = tok
                            .split('/')
                            .next()
                            .unwrap_or("")
                            .parse()
                            .map_err(|_| at("bad face index"))?;
                        let i = if i < 0 { n + i } else { i - 1 };
                        u32::try_from(i).map_err(|_| at("face index out of range"))
                    })
                    .collect::<Result<Vec<u32>, _>>()?;
                if idx.len() < 3 {
                    return Err(at("a face needs at least three vertices"));
                }
                for k in 1..idx.len() - 1 {
                    triangles.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            _ => {}
        }
    }
    Ok(Mesh { vertices, triangles })
}

/// Checks each `element NAME COUNT` line of a PLY header before ply-rs sees it: ply-rs panics
/// on a count that does not fit u64 and allocates for whatever count is claimed. Every element
/// takes at least one byte, so a count above the file's length is refused.
fn check_ply_counts(path: &Path, bytes: &[u8]) -> Result<(), GeometryError> {
    let end = bytes
        .windows(10)
        .position(|w| w == b"end_header")
        .ok_or_else(|| parse_err(path, "no 'end_header' line: not a PLY file"))?;
    let header = String::from_utf8_lossy(&bytes[..end]);
    for line in header.lines() {
        let mut words = line.split_whitespace();
        match words.next() {
            // ply-rs parses the version with an unwrap; PLY has only 1.0.
            Some("format") => {
                let kind = words.next().unwrap_or("");
                let version = words.next().unwrap_or("");
                let known = ["ascii", "binary_little_endian", "binary_big_endian"].contains(&kind);
                if !known || !matches!(version, "1.0" | "1") {
                    return Err(parse_err(
                        path,
                        format!("format line '{line}': expected ascii or binary_little/big_endian, version 1.0"),
                    ));
                }
                continue;
            }
            Some("element") => {}
            _ => continue,
        }
        let (name, count) = (words.next().unwrap_or(""), words.next().unwrap_or(""));
        match count.parse::<u64>() {
            Ok(n) if n <= bytes.len() as u64 => {}
            _ => {
                return Err(parse_err(
                    path,
                    format!(
                        "element '{name}' claims {count} items, more than this {}-byte file can hold",
                        bytes.len()
                    ),
                ))
            }
        }
    }
    Ok(())
}

fn read_ply(path: &Path) -> Result<Mesh, GeometryError> {
    use ply_rs::ply::Property;
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    check_ply_counts(path, &bytes)?;
    let parser = ply_rs::parser::Parser::<ply_rs::ply::DefaultElement>::new();
    let ply = parser
        .read_ply(&mut std::io::Cursor::new(&bytes))
        .map_err(|e| parse_err(path, e))?;
    let scalar = |p: &Property| -> Option<f64> {
        Some(match *p {
            Property::Float(v) => v as f64,
            Property::Double(v) => v,
            Property::Char(v) => v as f64,
            Property::UChar(v) => v as f64,
            Property::Short(v) => v as f64,
            Property::UShort(v) => v as f64,
            Property::Int(v) => v as f64,
            Property::UInt(v) => v as f64,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<i64>> {
        Some(match p {
            Property::ListChar(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUChar(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListShort(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUShort(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListInt(v) => v.iter().map(|&x| x as i64).collect(),
            Property::ListUInt(v) => v.iter().map(|&x| x as i64).collect(),
            _ => return None,
        })
    };
    let verts = ply
        .payload
        .get("vertex")
        .ok_or_else(|| parse_err(path, "no 'vertex' element"))?;
    let mut vertices = Vec::with_capacity(verts.len());
    for (i, v) in verts.iter().enumerate() {
        let mut p = [0f32; 3];
        for (k, name) in ["x", "y", "z"].iter().enumerate() {
            p[k] = v
                .get(*name)
                .and_then(scalar)
                .ok_or_else(|| parse_err(path, format!("vertex {i} has no numeric '{name}'")))?
                as f32;
        }
        vertices.push(p);
    }
    let mut triangles = Vec::new();
    for (i, f) in ply.payload.get("face").into_iter().flatten().enumerate() {
        let idx = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(list)
            .ok_or_else(|| parse_err(path, format!("face {i} has no 'vertex_indices' list")))?;
        if idx.len() < 3 || idx.iter().any(|&k| k < 0 || k > u32::MAX as i64) {
            return Err(parse_err(path, format!("face {i} has bad indices {idx:?}")));
        }
        // Fan-triangulate polygons.
        for k in 1..idx.len() - 1 {
            triangles.push([idx[0] as u32, idx[k] as u32, idx[k + 1] as u32]);
        }
    }
    Ok(Mesh { vertices, triangles })
}

/// STL, ASCII or binary; stl_io merges the per-triangle corners into shared vertices.
fn read_stl(path: &Path) -> Result<Mesh, GeometryError> {
    let file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut reader = std::io::BufReader::new(file);
    let indexed = stl_io::read_stl(&mut reader).map_err(|e| parse_err(path, e))?;
    Ok(Mesh {
        vertices: indexed.vertices.iter().map(|v| [v[0], v[1], v[2]]).collect(),
        triangles: indexed.faces.iter().map(|f| f.vertices.map(|i| i as u32)).collect(),
    })
}

/// OFF (Object File Format): `OFF`, counts, vertices, then faces as `n i0 … in-1`
/// (fan-triangulated). Comments (`#`) and per-element colours after the indices are ignored.
fn read_off(path: &Path) -> Result<Mesh, GeometryError> {
    let text = std::fs::read_to_string(path).map_err(io_err(path))?;
    let mut tokens = text
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .flat_map(|l| l.split_whitespace())
        .peekable();
    match tokens.next() {
        Some(h) if h.ends_with("OFF") => {}
        _ => return Err(parse_err(path, "missing the OFF header")),
    }
    let mut next_num = |what: &str| -> Result<f64, GeometryError> {
        tokens
            .next()
            .and_then(|t| t.parse::<f64>().ok())
            .ok_or_else(|| parse_err(path, format!("expected {what}")))
    };
    // A count is checked against the file's length before anything is allocated for it: a
    // vertex takes at least 6 bytes ("0 0 0\n"), a face at least 8 ("3 0 1 2\n").
    let count = |n: f64, what: &str, bytes_each: usize| -> Result<usize, GeometryError> {
        if n < 0.0 || n.fract() != 0.0 || n * bytes_each as f64 > text.len() as f64 {
            return Err(parse_err(
                path,
                format!("{what} {n} is not a count this {}-byte file can hold", text.len()),
            ));
        }
        Ok(n as usize)
    };
    let nv = count(next_num("the vertex count")?, "the vertex count", 6)?;
    let nf = count(next_num("the face count")?, "the face count", 8)?;
    let _edges = next_num("the edge count")?;
    let mut vertices = Vec::with_capacity(nv);
    for i in 0..nv {
        let mut p = [0f32; 3];
        for c in &mut p {
            *c = next_num(&format!("vertex {i} coordinates"))? as f32;
        }
        vertices.push(p);
    }
    let mut triangles = Vec::with_capacity(nf);
    for f in 0..nf {
        let what = format!("face {f}'s vertex count");
        let n = count(next_num(&what)?, &what, 2)?;
        let mut idx = Vec::with_capacity(n);
        for _ in 0..n {
            let i = next_num(&format!("face {f}'s indices"))?;
            if i < 0.0 || i.fract() != 0.0 || i >= nv as f64 {
                return Err(parse_err(
                    path,
                    format!("face {f} has index {i}; the file has {nv} vertices"),
                ));
            }
            idx.push(i as u32);
        }
        if n < 3 {
            return Err(parse_err(path, format!("face {f} has {n} vertices")));
        }
        for k in 1..n - 1 {
            triangles.push([idx[0], idx[k], idx[k + 1]]);
        }
    }
    Ok(Mesh { vertices, triangles })
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, then a rename, so `path`
/// holds either its old content or all of the new. On failure (a full disk, a missing
/// permission) the temporary file is removed and nothing is left behind.
///
/// A `path` that exists and is not a regular file is written to directly: a device or a pipe
/// (`/dev/stdout`, `/dev/null`) must not be replaced by a regular file, and a folder is refused.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), GeometryError> {
    if let Ok(meta) = std::fs::metadata(path) {
        if meta.is_dir() {
            let cause = std::io::Error::new(std::io::ErrorKind::IsADirectory, "a folder: give a file name");
            return Err(io_err(path)(cause));
        }
        if !meta.is_file() {
            return std::fs::write(path, bytes).map_err(io_err(path));
        }
    }
    let tmp: PathBuf = {
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(format!(".tmp{}", std::process::id()));
        path.with_file_name(name)
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    let written = std::fs::write(&tmp, bytes)
        .map_err(io_err(&tmp))
        .and_then(|()| std::fs::rename(&tmp, path).map_err(io_err(path)));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    written
}

/// Removes `path`, a file that marks an output finished (a grasp set's manifest, a report),
/// if it is there: a run removes the earlier run's mark before writing anything else, so a
/// run killed half-way leaves no mark beside files it did not finish.
pub fn remove_finished_mark(path: &Path) -> Result<(), GeometryError> {
    match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(io_err(path)(e)),
        _ => Ok(()),
    }
}

/// The process id in the name of a [`write_atomic`] temporary file (`NAME.tmpPID`).
fn temporary_of(name: &str) -> Option<u32> {
    let (_, pid) = name.rsplit_once(".tmp")?;
    (!pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit()))
        .then(|| pid.parse().ok())
        .flatten()
}

/// Removes, in `dir` and its subfolders (two levels), the temporary files that writes of
/// processes no longer running left behind (killed during [`write_atomic`]). Only where
/// `/proc` tells which processes run; elsewhere nothing is removed.
pub fn remove_stale_temporaries(dir: &Path) {
    let proc = Path::new("/proc/self");
    if !proc.exists() {
        return;
    }
    fn walk(dir: &Path, depth: usize) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for entry in entries.flatten() {
            let path = entry.path();
            let Ok(kind) = entry.file_type() else {
                continue;
            };
            if kind.is_dir() && depth > 0 {
                walk(&path, depth - 1);
            } else if kind.is_file() {
                let stale = temporary_of(&entry.file_name().to_string_lossy())
                    .is_some_and(|pid| pid != std::process::id() && !Path::new(&format!("/proc/{pid}")).exists());
                if stale {
                    let _ = std::fs::remove_file(&path);
                }
            }
        }
    }
    walk(dir, 2);
}

/// Runs `work`, which writes the folder `out`. If it fails and `out` did not exist before, the
/// folder is removed: a failed run leaves no half-made output where a finished one would be.
/// (A folder that existed is left as it is: it may hold what an earlier run made.)
pub fn in_new_folder<T, E>(out: &Path, work: impl FnOnce() -> Result<T, E>) -> Result<T, E> {
    let existed = out.exists();
    let result = work();
    if result.is_err() && !existed {
        let _ = std::fs::remove_dir_all(out);
    }
    result
}

/// Writes a mesh, choosing OBJ or PLY by extension. `colours`, when given, has one entry per vertex.
pub fn write_mesh(path: &Path, mesh: &Mesh, colours: Option<&[[u8; 3]]>) -> Result<(), GeometryError> {
    if let Some(c) = colours {
        if c.len() != mesh.vertices.len() {
            return Err(GeometryError::Invalid {
                file: Some(path.to_path_buf()),
                reason: format!("{} colours for {} vertices", c.len(), mesh.vertices.len()),
            });
        }
    }
    let bytes = match ext(path).as_str() {
        "obj" => obj_bytes(mesh, colours),
        "ply" => ply_bytes(mesh, colours),
        _ => {
            return Err(GeometryError::UnsupportedFormat {
                file: path.to_path_buf(),
                expected: ".obj, .ply",
            })
        }
    };
    write_atomic(path, &bytes)
}

fn obj_bytes(mesh: &Mesh, colours: Option<&[[u8; 3]]>) -> Vec<u8> {
    let mut out = Vec::new();
    writeln!(
        out,
        "# grasptta mesh: {} vertices, {} triangles, metres",
        mesh.vertices.len(),
        mesh.triangles.len()
    )
    .unwrap();
    for (i, v) in mesh.vertices.iter().enumerate() {
        match colours {
            // The widely read "v x y z r g b" extension, colours in [0, 1].
            Some(c) => writeln!(
                out,
                "v {} {} {} {:.4} {:.4} {:.4}",
                v[0],
                v[1],
                v[2],
                c[i][0] as f32 / 255.0,
                c[i][1] as f32 / 255.0,
                c[i][2] as f32 / 255.0
            ),
            None => writeln!(out, "v {} {} {}", v[0], v[1], v[2]),
        }
        .unwrap();
    }
    for t in &mesh.triangles {
        writeln!(out, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1).unwrap();
    }
    out
}

fn ply_bytes(mesh: &Mesh, colours: Option<&[[u8; 3]]>) -> Vec<u8> {
    let mut out = Vec::new();
    writeln!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment grasptta mesh, metres"
    )
    .unwrap();
    writeln!(out, "element vertex {}", mesh.vertices.len()).unwrap();
    writeln!(out, "property float x\nproperty float y\nproperty float z").unwrap();
    if colours.is_some() {
        writeln!(out, "property uchar red\nproperty uchar green\nproperty uchar blue").unwrap();
    }
    writeln!(out, "element face {}", mesh.triangles.len()).unwrap();
    writeln!(out, "property list uchar uint vertex_indices\nend_header").unwrap();
    for (i, v) in mesh.vertices.iter().enumerate() {
        for c in v {
            out.extend_from_slice(&c.to_le_bytes());
        }
        if let Some(c) = colours {
            out.extend_from_slice(&c[i]);
        }
    }
    for t in &mesh.triangles {
        out.push(3);
        for k in t {
            out.extend_from_slice(&k.to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// The unit cube [0,1]³, 8 vertices, 12 outward triangles.
    pub fn cube_mesh() -> Mesh {
        crate::shapes::cuboid([0.0; 3], [1.0; 3])
    }

    fn tmp(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("grasptta-geometry-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn obj_and_ply_round_trip() {
        let cube = cube_mesh();
        let colours: Vec<[u8; 3]> = (0..8).map(|i| [i * 30, 255 - i * 30, 7]).collect();
        for name in ["c.obj", "c.ply", "plain.obj", "plain.ply"] {
            let p = tmp(name);
            let c = (!name.starts_with("plain")).then_some(colours.as_slice());
            write_mesh(&p, &cube, c).unwrap();
            let back = read_mesh(&p).unwrap();
            assert_eq!(back, cube, "{name}");
        }
    }

    #[test]
    fn stl_and_off_give_the_cube() {
        let cube = cube_mesh();
        // Binary STL written by hand: 80-byte header, count, then normal + 3 corners + attribute.
        let mut stl = vec![0u8; 80];
        stl.extend_from_slice(&(cube.triangles.len() as u32).to_le_bytes());
        for t in &cube.triangles {
            stl.extend_from_slice(&[0u8; 12]);
            for &i in t {
                for c in cube.vertices[i as usize] {
                    stl.extend_from_slice(&c.to_le_bytes());
                }
            }
            stl.extend_from_slice(&[0u8; 2]);
        }
        let p = tmp("cube.stl");
        std::fs::write(&p, stl).unwrap();
        let m = read_mesh(&p).unwrap();
        assert_eq!(m.triangles.len(), 12);
        assert_eq!(m.vertices.len(), 8, "corners are merged");
        assert!((m.signed_volume() - 1.0).abs() < 1e-9);
        crate::topology::edge_report(&m)
            .is_watertight()
            .then_some(())
            .expect("watertight");
        // OFF with a comment, quads and the cube's faces.
        let mut off = String::from("OFF # a cube\n8 6 0\n");
        for v in &cube.vertices {
            off += &format!("{} {} {}\n", v[0], v[1], v[2]);
        }
        for q in cube.triangles.chunks(2) {
            off += &format!("4 {} {} {} {}\n", q[0][0], q[0][1], q[0][2], q[1][2]);
        }
        let p = tmp("cube.off");
        std::fs::write(&p, off).unwrap();
        assert_eq!(read_mesh(&p).unwrap(), cube);
        let p = tmp("bad.off");
        std::fs::write(&p, "OFF\n3 1 0\n0 0 0\n1 0 0\n").unwrap();
        let e = read_mesh(&p).unwrap_err().to_string();
        assert!(e.contains("bad.off") && e.contains("expected"), "{e}");
    }

    #[test]
    fn ply_polygons_are_fan_triangulated() {
        let p = tmp("quad.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n",
        )
        .unwrap();
        let m = read_mesh(&p).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3]]);
    }

    #[test]
    fn bad_files_are_errors_naming_the_file() {
        let p = tmp("bad.obj");
        std::fs::write(&p, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n").unwrap();
        let e = read_mesh(&p).unwrap_err().to_string();
        assert!(e.contains("bad.obj"), "{e}");
        let p = tmp("empty.ply");
        std::fs::write(&p, "not a ply").unwrap();
        assert!(read_mesh(&p).unwrap_err().to_string().contains("empty.ply"));
        let e = read_mesh(Path::new("mesh.xyz")).unwrap_err().to_string();
        assert!(e.contains("unsupported"), "{e}");
        assert!(read_mesh(Path::new("/nonexistent/a.obj")).is_err());
    }

    /// A write that fails leaves neither the target nor its temporary file.
    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        if !Path::new("/proc/self").exists() {
            return;
        }
        let dir = std::env::temp_dir().join(format!("grasptta-geometry-stale-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("objects")).unwrap();
        // 4294967 is above Linux's largest process id: no such process runs.
        let own = format!("b.json.tmp{}", std::process::id());
        let names = ["a.json.tmp4294967", own.as_str(), "c.tmpx", "d.tmp", "manifest.json"];
        for n in names {
            std::fs::write(dir.join(n), "x").unwrap();
        }
        std::fs::write(dir.join("objects/e.ply.tmp4294967"), "x").unwrap();
        remove_stale_temporaries(&dir);
        let left = |p: &str| dir.join(p).exists();
        assert!(!left("a.json.tmp4294967") && !left("objects/e.ply.tmp4294967"));
        assert!(left(&own) && left("c.tmpx") && left("d.tmp") && left("manifest.json"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn devices_are_written_to_not_replaced() {
        // /dev/full fails every write with ENOSPC: the error names it, and it stays a device
        // (a rename over it would have made it a regular file).
        let full = Path::new("/dev/full");
        if full.exists() {
            let e = write_atomic(full, b"grasps").unwrap_err().to_string();
            assert!(e.contains("/dev/full") && e.contains("No space left"), "{e}");
            assert!(!std::fs::metadata(full).unwrap().is_file());
            let tmp_left = std::fs::read_dir("/dev")
                .unwrap()
                .filter_map(|e| e.ok())
                .any(|e| e.file_name().to_string_lossy().starts_with("full.tmp"));
            assert!(!tmp_left);
        }
        write_atomic(Path::new("/dev/null"), b"grasps").unwrap();
        assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
        let dir = std::env::temp_dir().join(format!("grasptta-geometry-dir-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = write_atomic(&dir, b"x").unwrap_err().to_string();
        assert!(e.contains("folder"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_failed_atomic_write_leaves_nothing() {
        // The rename fails: the target is a non-empty directory.
        let dir = tmp("occupied");
        std::fs::create_dir_all(dir.join("inside")).unwrap();
        let e = write_atomic(&dir, b"data").unwrap_err().to_string();
        assert!(e.contains("occupied"), "{e}");
        let parent = dir.parent().unwrap();
        let left: Vec<_> = std::fs::read_dir(parent)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with("occupied.tmp"))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }

    #[test]
    fn a_failed_run_leaves_no_new_folder_and_keeps_an_old_one() {
        let out = tmp("new");
        let failed: Result<(), std::io::Error> = in_new_folder(&out, || {
            std::fs::create_dir_all(out.join("objects"))?;
            std::fs::write(out.join("objects/a.obj"), "v 0 0 0")?;
            Err(std::io::Error::other("the disk is full"))
        });
        assert!(failed.is_err() && !out.exists());
        std::fs::create_dir_all(&out).unwrap();
        std::fs::write(out.join("earlier.json"), "{}").unwrap();
        let failed: Result<(), &str> = in_new_folder(&out, || Err("again"));
        assert!(failed.is_err() && out.join("earlier.json").exists());
        assert_eq!(in_new_folder(&tmp("ok"), || Ok::<_, ()>(3)), Ok(3));
    }

    /// Counts in headers are checked against the file's length before anything is allocated,
    /// and an index past the vertices is named.
    #[test]
    fn header_counts_that_lie_are_refused() {
        let cases: [(&str, &str, &str); 7] = [
            ("huge.off", "OFF\n2147483648 1 0\n0 0 0\n", "not a count"),
            ("negative.off", "OFF\n-3 1 0\n", "not a count"),
            (
                "wide_face.off",
                "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n99999999 0 1 2\n",
                "not a count",
            ),
            ("index.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n", "index 7"),
            (
                "huge.ply",
                "ply\nformat ascii 1.0\nelement vertex 99999999999999999999999\nproperty float x\nend_header\n",
                "claims 99999999999999999999999",
            ),
            (
                "big.ply",
                "ply\nformat ascii 1.0\nelement vertex 4294967296\nproperty float x\nend_header\n0\n",
                "claims 4294967296",
            ),
            (
                "version.ply",
                "ply\nformat binary_little_endian 18446744073709551616\nelement vertex 1\nproperty float x\nend_header\n0000",
                "version 1.0",
            ),
        ];
        for (name, text, expect) in cases {
            let p = tmp(name);
            std::fs::write(&p, text).unwrap();
            let e = read_mesh(&p).unwrap_err().to_string();
            assert!(e.contains(name) && e.contains(expect), "{name}: {e}");
        }
        // The same files with honest counts read.
        let p = tmp("honest.off");
        std::fs::write(&p, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n").unwrap();
        assert_eq!(read_mesh(&p).unwrap().triangles, vec![[0, 1, 2]]);
    }
}
