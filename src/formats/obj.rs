//! Wavefront OBJ meshes: read through `tobj` (untriangulated; n-gons ear-clipped by
//! `core::mesh::triangulate`), written with `v`, `vt` and `f v/vt`.

use crate::core::mesh::{CleanReport, Mesh};
use crate::error::ParseError;
use glam::{DVec2, DVec3};

/// An OBJ's `v` statements in file order (continued lines joined as [`read`] joins them), each
/// parsed as the reader parses it (f64; a `w` component ignored).
pub fn vertices(bytes: &[u8]) -> Result<Vec<DVec3>, ParseError> {
    let text = String::from_utf8_lossy(bytes).replace("\\\r\n", " ").replace("\\\n", " ");
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let Some(rest) = line.trim_start().strip_prefix("v ").or_else(|| line.trim_start().strip_prefix("v\t")) else { continue };
        let mut xyz = rest.split_whitespace().map(str::parse::<f64>);
        match (xyz.next(), xyz.next(), xyz.next()) {
            (Some(Ok(x)), Some(Ok(y)), Some(Ok(z))) => out.push(DVec3::new(x, y, z)),
            _ => return Err(ParseError(format!("OBJ line {}: a vertex needs three numbers", n + 1))),
        }
    }
    Ok(out)
}

/// Reads an OBJ mesh (all objects and groups; materials ignored).
pub fn read(bytes: &[u8], report: &mut CleanReport) -> Result<Mesh, ParseError> {
    // Material statements are dropped before parsing: materials are not needed, and `tobj`
    // fails on a `usemtl` whose library is missing or empty (wallhole.obj).
    // Lines continued with a trailing backslash (wallhole.obj) are joined first.
    let text = String::from_utf8_lossy(bytes).replace("\\\r\n", " ").replace("\\\n", " ");
    let filtered: String = text
        .lines()
        .filter(|l| {
            let t = l.trim_start();
            !(t.starts_with("mtllib") || t.starts_with("usemtl"))
        })
        .flat_map(|l| [l, "\n"])
        .collect();
    let mut reader = std::io::Cursor::new(filtered.into_bytes());
    let opts = tobj::LoadOptions { single_index: false, triangulate: false, ignore_points: true, ignore_lines: true };
    // Materials are not needed (and often missing): never load them.
    let (models, _) =
        tobj::load_obj_buf(&mut reader, &opts, |_| Ok((Vec::new(), Default::default()))).map_err(|e| ParseError(format!("OBJ: {e}")))?;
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
                .ok_or_else(|| ParseError("OBJ face indices truncated".into()))?
                .iter()
                .map(|&i| i + pbase)
                .collect();
            if corners.iter().any(|&i| i as usize >= mesh.positions.len()) {
                return Err(ParseError("OBJ face refers to a vertex that does not exist".into()));
            }
            let uv: Option<Vec<u32>> =
                if all_uv { mm.texcoord_indices.get(at..at + k).map(|s| s.iter().map(|&i| i + tbase).collect()) } else { None };
            if let Some(uv) = &uv {
                if uv.iter().any(|&i| i as usize >= mesh.uvs.len()) {
                    return Err(ParseError("OBJ face refers to a texture coordinate that does not exist".into()));
                }
            }
            mesh.push_polygon(&corners, uv.as_deref(), report);
            at += k;
        }
    }
    Ok(mesh)
}

/// Writes `mesh` as Wavefront OBJ (`v`, `vt`, `f v/vt`), UVs included when present.
pub fn write(mesh: &Mesh, w: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(w, "# written by gtex: {} vertices, {} triangles", mesh.positions.len(), mesh.triangles.len())?;
    for p in &mesh.positions {
        writeln!(w, "v {} {} {}", p.x, p.y, p.z)?;
    }
    for t in &mesh.uvs {
        writeln!(w, "vt {} {}", t.x, t.y)?;
    }
    for (k, t) in mesh.triangles.iter().enumerate() {
        match &mesh.uv_triangles {
            Some(uv) => writeln!(w, "f {}/{} {}/{} {}/{}", t[0] + 1, uv[k][0] + 1, t[1] + 1, uv[k][1] + 1, t[2] + 1, uv[k][2] + 1)?,
            None => writeln!(w, "f {} {} {}", t[0] + 1, t[1] + 1, t[2] + 1)?,
        }
    }
    Ok(())
}
