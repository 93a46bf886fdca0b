//! Mesh loaders: OBJ (through `tobj`, untriangulated, then ear-clipped here), PLY (gtex's own PLY
//! parser, faces as lists), glTF/GLB (every triangle primitive of the default scene, or of all
//! scenes, with its node transforms).

use super::{triangulate, CleanReport, Mesh};
use crate::error::{Error, Result, WithPath};
use crate::io::ply;
use glam::{DMat4, DVec2, DVec3};
use std::path::Path;

/// Loads and cleans a mesh; refuses non-finite data with an error naming the file.
pub fn load(path: &Path) -> Result<(Mesh, CleanReport)> {
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("").to_ascii_lowercase();
    let mut report = CleanReport::default();
    let mut mesh = if name.ends_with(".obj") {
        load_obj(path, &mut report)?
    } else if name.ends_with(".ply") {
        load_ply(path, &mut report)?
    } else if name.ends_with(".glb") || name.ends_with(".gltf") {
        load_gltf(path, &mut report)?
    } else {
        return Err(Error::unsupported(path, "unknown mesh format (use .obj, .ply, .glb or .gltf)"));
    };
    mesh.check_finite().map_err(|m| Error::invalid(path, m))?;
    report.input_vertices = mesh.positions.len();
    report.input_triangles = mesh.triangles.len();
    mesh.clean(&mut report);
    if mesh.triangles.is_empty() {
        return Err(Error::invalid(path, "the mesh has no triangles with area"));
    }
    Ok((mesh, report))
}

/// Appends polygon `corners` (position indices, optional UV indices) as triangles.
fn push_polygon(mesh: &mut Mesh, corners: &[u32], uv: Option<&[u32]>, report: &mut CleanReport) {
    if corners.len() > 3 {
        report.ngons_triangulated += 1;
    }
    let pos: Vec<DVec3> = corners.iter().map(|&i| mesh.positions[i as usize]).collect();
    for t in triangulate(&pos) {
        mesh.triangles.push(t.map(|k| corners[k]));
        if let (Some(uvt), Some(uv)) = (mesh.uv_triangles.as_mut(), uv) {
            uvt.push(t.map(|k| uv[k]));
        }
    }
}

fn load_obj(path: &Path, report: &mut CleanReport) -> Result<Mesh> {
    // Material statements are dropped before parsing: materials are not needed, and `tobj`
    // fails on a `usemtl` whose library is missing or empty (wallhole.obj).
    let text = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // Lines continued with a trailing backslash (wallhole.obj) are joined first.
    let text = String::from_utf8_lossy(&text).replace("\\\r\n", " ").replace("\\\n", " ");
    let filtered: String = text
        .lines()
        .filter(|l| {
            let t = l.trim_start();
            !(t.starts_with("mtllib") || t.starts_with("usemtl"))
        })
        .flat_map(|l| [l, "\n"])
        .collect();
    let mut reader = std::io::Cursor::new(filtered.into_bytes());
    let opts = tobj::LoadOptions { single_index: false, triangulate: false, ignore_points: true, ignore_lines: true, ..Default::default() };
    // Materials are not needed (and often missing): never load them.
    let (models, _) = tobj::load_obj_buf(&mut reader, &opts, |_| Ok((Vec::new(), Default::default())))
        .map_err(|e| Error::format(path, format!("OBJ: {e}")))?;
    let mut mesh = Mesh::default();
    let all_uv = models.iter().all(|m| !m.mesh.texcoord_indices.is_empty() || m.mesh.indices.is_empty());
    if all_uv {
        mesh.uv_triangles = Some(Vec::new());
    }
    for m in &models {
        let mm = &m.mesh;
        let (pbase, tbase) = (mesh.positions.len() as u32, mesh.uvs.len() as u32);
        let nv = mm.positions.len() / 3;
        mesh.positions.extend((0..nv).map(|i| DVec3::new(mm.positions[3 * i], mm.positions[3 * i + 1], mm.positions[3 * i + 2])));
        mesh.uvs.extend((0..mm.texcoords.len() / 2).map(|i| DVec2::new(mm.texcoords[2 * i], mm.texcoords[2 * i + 1])));
        let arities: Vec<u32> = if mm.face_arities.is_empty() { vec![3; mm.indices.len() / 3] } else { mm.face_arities.clone() };
        let mut at = 0usize;
        for &k in &arities {
            let k = k as usize;
            let corners: Vec<u32> = mm
                .indices
                .get(at..at + k)
                .ok_or_else(|| Error::format(path, "OBJ face indices truncated"))?
                .iter()
                .map(|&i| i + pbase)
                .collect();
            if corners.iter().any(|&i| i as usize >= mesh.positions.len()) {
                return Err(Error::format(path, "OBJ face refers to a vertex that does not exist"));
            }
            let uv: Option<Vec<u32>> =
                if all_uv { mm.texcoord_indices.get(at..at + k).map(|s| s.iter().map(|&i| i + tbase).collect()) } else { None };
            if let Some(uv) = &uv {
                if uv.iter().any(|&i| i as usize >= mesh.uvs.len()) {
                    return Err(Error::format(path, "OBJ face refers to a texture coordinate that does not exist"));
                }
            }
            push_polygon(&mut mesh, &corners, uv.as_deref(), report);
            at += k;
        }
    }
    Ok(mesh)
}

fn load_ply(path: &Path, report: &mut CleanReport) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = ply::parse_header(&bytes).at(path)?;
    let tables = ply::read_tables(&bytes, &h, &|n| n == "vertex" || n == "face").at(path)?;
    let get = |n: &str| tables.iter().find(|(name, _)| name == n).map(|(_, t)| t);
    let v = get("vertex").ok_or_else(|| Error::format(path, "PLY mesh has no 'vertex' element"))?;
    let f = get("face").ok_or_else(|| Error::format(path, "PLY mesh has no 'face' element (a splat file?)"))?;
    let col = |n: &str| v.scalar(n).ok_or_else(|| Error::format(path, format!("PLY vertex property '{n}' is missing")));
    let (x, y, z) = (col("x")?, col("y")?, col("z")?);
    let mut mesh = Mesh::default();
    mesh.positions = (0..v.count).map(|i| DVec3::new(x.get(i), y.get(i), z.get(i))).collect();
    let uv = [("u", "v"), ("s", "t"), ("texture_u", "texture_v")].into_iter().find_map(|(a, b)| Some((v.scalar(a)?, v.scalar(b)?)));
    if let Some((u, w)) = uv {
        mesh.uvs = (0..v.count).map(|i| DVec2::new(u.get(i), w.get(i))).collect();
        mesh.uv_triangles = Some(Vec::new());
    }
    let list = f
        .list("vertex_indices")
        .or_else(|| f.list("vertex_index"))
        .ok_or_else(|| Error::format(path, "PLY face has no 'vertex_indices' list"))?;
    for r in 0..f.count {
        let corners: Vec<u32> = list.row(r).iter().map(|&i| i as u32).collect();
        if corners.iter().any(|&i| i as usize >= mesh.positions.len()) || list.row(r).iter().any(|&i| i < 0.0) {
            return Err(Error::format(path, format!("PLY face {r} refers to a vertex that does not exist")));
        }
        let uvc = mesh.uv_triangles.is_some().then(|| corners.clone());
        push_polygon(&mut mesh, &corners, uvc.as_deref(), report);
    }
    Ok(mesh)
}

fn load_gltf(path: &Path, report: &mut CleanReport) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    // The gltf crate rejects KHR_gaussian_splatting's colon attribute names: hide them (their
    // primitives are POINTS, which a mesh load skips anyway).
    let bytes = if bytes.starts_with(b"glTF") && bytes.windows(23).any(|w| w == b"KHR_gaussian_splatting:") {
        crate::export::glb::rewrite_json(&bytes, crate::export::glb::strip_splat_attributes).map_err(|m| Error::format(path, m))?
    } else {
        bytes
    };
    let g = gltf::Gltf::from_slice(&bytes).map_err(|e| Error::format(path, format!("glTF: {e}")))?;
    let buffers =
        gltf::import_buffers(&g.document, path.parent(), g.blob.clone()).map_err(|e| Error::format(path, format!("glTF buffers: {e}")))?;
    let mut mesh = Mesh { uv_triangles: Some(Vec::new()), ..Default::default() };
    let mut any_without_uv = false;
    let scenes: Vec<gltf::Scene> = match g.document.default_scene() {
        Some(s) => vec![s],
        None => g.document.scenes().collect(),
    };
    let mut stack: Vec<(gltf::Node, DMat4)> = scenes.iter().flat_map(|s| s.nodes().map(|n| (n, DMat4::IDENTITY))).collect();
    while let Some((node, parent)) = stack.pop() {
        let local = DMat4::from_cols_array_2d(&node.transform().matrix().map(|c| c.map(|v| v as f64)));
        let world = parent * local;
        for child in node.children() {
            stack.push((child, world));
        }
        let Some(m) = node.mesh() else { continue };
        for prim in m.primitives() {
            // Points and lines (splat primitives among them) are not surface.
            if !matches!(prim.mode(), gltf::mesh::Mode::Triangles | gltf::mesh::Mode::TriangleStrip | gltf::mesh::Mode::TriangleFan) {
                continue;
            }
            let reader = prim.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
            let Some(positions) = reader.read_positions() else { continue };
            let base = mesh.positions.len() as u32;
            mesh.positions.extend(positions.map(|p| world.transform_point3(DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64))));
            let count = mesh.positions.len() as u32 - base;
            let uvbase = mesh.uvs.len() as u32;
            match reader.read_tex_coords(0) {
                Some(tc) => mesh.uvs.extend(tc.into_f32().map(|t| DVec2::new(t[0] as f64, t[1] as f64))),
                None => any_without_uv = true,
            }
            let idx: Vec<u32> = match reader.read_indices() {
                Some(i) => i.into_u32().collect(),
                None => (0..count).collect(),
            };
            if idx.iter().any(|&i| i >= count) {
                return Err(Error::format(path, format!("glTF mesh '{}': index out of range", m.name().unwrap_or("?"))));
            }
            let tris: Vec<[u32; 3]> = match prim.mode() {
                gltf::mesh::Mode::Triangles => idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
                gltf::mesh::Mode::TriangleStrip => (0..idx.len().saturating_sub(2))
                    .map(|k| if k % 2 == 0 { [idx[k], idx[k + 1], idx[k + 2]] } else { [idx[k + 1], idx[k], idx[k + 2]] })
                    .collect(),
                gltf::mesh::Mode::TriangleFan => (1..idx.len().saturating_sub(1)).map(|k| [idx[0], idx[k], idx[k + 1]]).collect(),
                _ => continue,
            };
            for t in tris {
                mesh.triangles.push(t.map(|i| i + base));
                if let Some(u) = mesh.uv_triangles.as_mut() {
                    u.push(t.map(|i| i + uvbase));
                }
            }
        }
    }
    if any_without_uv {
        mesh.uv_triangles = None;
        mesh.uvs.clear();
    }
    let _ = report;
    Ok(mesh)
}
