//! `gtex validate`: a splat glTF checked against the `KHR_gaussian_splatting` rules gtex knows,
//! one [`Violation`] per rule broken (with how many splats break it and the first), so another
//! project's CI can gate on it. Reads the raw accessors (nothing is normalised or clamped first,
//! unlike [`super::splats::read`], which must make a usable set of splats).
//!
//! The rules: the extension is declared in `extensionsUsed`; each splat primitive has mode
//! POINTS (0) and the attributes `POSITION`, `…:ROTATION`, `…:SCALE`, `…:OPACITY` and
//! `…:SH_DEGREE_0_COEF_0`, of the types and component types the extension allows (normalized
//! integers for rotations and opacities; `KHR_mesh_quantization`'s for positions, scales and SH
//! when the file declares it); every attribute has the same count; SH attributes come in whole
//! degrees (all 2l + 1 coefficients of each degree up to the highest, none beyond); `POSITION`
//! has `min`/`max` holding every position; values are finite, rotations unit length (within
//! 1e-3, or the quantization step for normalized integers), scales positive (linear, not
//! logarithmic), opacities in [0, 1] (linear, not logits).

use super::document::{Components, Document};
use serde::Serialize;
use serde_json::Value;

const EXT: &str = "KHR_gaussian_splatting";

/// One rule broken.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Violation {
    /// A short stable name (`rotation-unit`, `scale-positive`, …).
    pub rule: &'static str,
    /// Mesh and primitive (None for rules of the whole document).
    pub primitive: Option<(usize, usize)>,
    pub message: String,
}

/// What a valid file holds, for the report.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Summary {
    pub primitives: usize,
    pub splats: usize,
    pub sh_degree: u8,
}

fn first_bad<T>(v: &[T], per: usize, bad: impl Fn(&[T]) -> bool) -> Option<(usize, usize)> {
    let mut count = 0;
    let mut first = None;
    for (i, e) in v.chunks_exact(per).enumerate() {
        if bad(e) {
            count += 1;
            first.get_or_insert(i);
        }
    }
    first.map(|f| (count, f))
}

/// Checks every `KHR_gaussian_splatting` primitive of `doc`.
pub fn validate(doc: &Document) -> (Vec<Violation>, Summary) {
    let mut out = Vec::new();
    let mut sum = Summary::default();
    let used: Vec<&str> = doc.json["extensionsUsed"].as_array().into_iter().flatten().filter_map(Value::as_str).collect();
    let quantization = used.contains(&"KHR_mesh_quantization");
    let mut any = false;
    for (mi, mesh) in doc.json["meshes"].as_array().into_iter().flatten().enumerate() {
        for (pi, prim) in mesh["primitives"].as_array().into_iter().flatten().enumerate() {
            if prim["extensions"].get(EXT).is_none() {
                continue;
            }
            any = true;
            sum.primitives += 1;
            check_primitive(doc, prim, (mi, pi), quantization, &mut out, &mut sum);
        }
    }
    if !any {
        out.push(Violation { rule: "no-splats", primitive: None, message: format!("no mesh primitive carries {EXT}") });
    } else if !used.contains(&EXT) {
        out.push(Violation { rule: "extension-used", primitive: None, message: format!("{EXT} is used but not listed in extensionsUsed") });
    }
    (out, sum)
}

fn check_primitive(doc: &Document, prim: &Value, at: (usize, usize), quantization: bool, out: &mut Vec<Violation>, sum: &mut Summary) {
    let mut v = |rule: &'static str, message: String| out.push(Violation { rule, primitive: Some(at), message });
    if prim["mode"].as_u64() != Some(0) {
        v("mode", format!("mode is {} where POINTS (0) is required", prim["mode"]));
    }
    let a = &prim["attributes"];
    let names: Vec<String> = a.as_object().map(|o| o.keys().cloned().collect()).unwrap_or_default();
    // Which SH coefficients are there.
    let mut sh_present = [[false; 7]; 4];
    for n in &names {
        if let Some(rest) = n.strip_prefix(&format!("{EXT}:SH_DEGREE_")) {
            let parsed = rest.split_once("_COEF_").and_then(|(l, m)| Some((l.parse::<usize>().ok()?, m.parse::<usize>().ok()?)));
            match parsed {
                Some((l, m)) if l <= 3 && m <= 2 * l => sh_present[l][m] = true,
                _ => v("sh-set", format!("{n} is not an SH coefficient of degree 0–3")),
            }
        }
    }
    let degree = (0..4).rev().find(|&l| sh_present[l].iter().any(|&p| p)).unwrap_or(0);
    // (Degree 0 is a required attribute, checked with the others.)
    for l in 1..=degree {
        let missing: Vec<String> = (0..=2 * l).filter(|&m| !sh_present[l][m]).map(|m| format!("SH_DEGREE_{l}_COEF_{m}")).collect();
        if !missing.is_empty() {
            v("sh-set", format!("degree {l} lacks {}", missing.join(", ")));
        }
    }
    if let Some(spz) = prim["extensions"][EXT]["extensions"].get(super::splats::SPZ_EXT) {
        check_spz(doc, spz, a, &names, at, out, sum);
        return;
    }
    let float_q = if quantization { Components::FloatOrNormalized } else { Components::Float };
    let required: [(&str, usize, Components); 5] = [
        ("POSITION", 3, float_q),
        ("ROTATION", 4, Components::FloatOrNormalized),
        ("SCALE", 3, float_q),
        ("OPACITY", 1, Components::FloatOrNormalized),
        ("SH_DEGREE_0_COEF_0", 3, float_q),
    ];
    let mut values: Values = Vec::new();
    let mut counts: Vec<(String, usize)> = Vec::new();
    for (short, comps, kind) in required {
        let name = if short == "POSITION" { short.to_string() } else { format!("{EXT}:{short}") };
        match a.get(&name) {
            None => {
                v("attribute-missing", format!("{name} is missing"));
                values.push(None);
            }
            Some(idx) => match doc.read(idx, comps, kind) {
                Ok(x) => {
                    counts.push((name, x.len() / comps));
                    values.push(Some(x));
                }
                Err(e) => {
                    v("accessor", format!("{name}: {e}"));
                    values.push(None);
                }
            },
        }
    }
    let mut sh_vals = Vec::new();
    for l in 0..=degree {
        for m in 0..=2 * l {
            if !sh_present[l][m] || (l, m) == (0, 0) {
                continue;
            }
            let name = format!("{EXT}:SH_DEGREE_{l}_COEF_{m}");
            match doc.read(&a[&name], 3, float_q) {
                Ok(x) => {
                    counts.push((name, x.len() / 3));
                    sh_vals.push(x);
                }
                Err(e) => v("accessor", format!("{name}: {e}")),
            }
        }
    }
    if let Some((first, n)) = counts.first().cloned() {
        let odd: Vec<String> = counts.iter().filter(|c| c.1 != n).map(|c| format!("{} has {}", c.0, c.1)).collect();
        if !odd.is_empty() {
            v("count", format!("{first} has {n} elements but {}", odd.join(", ")));
        }
        sum.splats += n;
    }
    sum.sh_degree = sum.sh_degree.max(degree as u8);
    check_values(doc, a, &values, &sh_vals, at, out);
}

type Values = Vec<Option<Vec<f64>>>;

/// A primitive compressed with SPZ: its accessors (type, count, no data) and the decoded values.
fn check_spz(doc: &Document, spz: &Value, a: &Value, names: &[String], at: (usize, usize), out: &mut Vec<Violation>, sum: &mut Summary) {
    let ext = super::splats::SPZ_EXT;
    let used = doc.json["extensionsUsed"].as_array().into_iter().flatten().any(|u| u.as_str() == Some(ext));
    if !used {
        out.push(Violation {
            rule: "extension-used",
            primitive: Some(at),
            message: format!("{ext} is used but not listed in extensionsUsed"),
        });
    }
    let (pos, rot, scl, opa, sh, degree) = match super::splats::spz_attributes(doc, spz, a) {
        Ok(x) => x,
        Err(e) => {
            out.push(Violation { rule: "spz-payload", primitive: Some(at), message: e.0 });
            return;
        }
    };
    let n = pos.len() / 3;
    sum.splats += n;
    sum.sh_degree = sum.sh_degree.max(degree);
    let mut expect: Vec<(String, &str)> = ["POSITION", "ROTATION", "SCALE", "OPACITY"]
        .iter()
        .zip(["VEC3", "VEC4", "VEC3", "SCALAR"])
        .map(|(k, t)| (if *k == "POSITION" { k.to_string() } else { format!("{EXT}:{k}") }, t))
        .collect();
    for l in 0..=degree as usize {
        for m in 0..=2 * l {
            expect.push((format!("{EXT}:SH_DEGREE_{l}_COEF_{m}"), "VEC3"));
        }
    }
    for (name, ty) in &expect {
        let acc = a.get(name).and_then(Value::as_u64).and_then(|i| doc.json["accessors"].get(i as usize));
        match acc {
            None => out.push(Violation { rule: "attribute-missing", primitive: Some(at), message: format!("{name} is missing") }),
            Some(acc) if acc["type"].as_str() != Some(ty) || acc["count"].as_u64() != Some(n as u64) => out.push(Violation {
                rule: "count",
                primitive: Some(at),
                message: format!("{name} is {} × {} where the SPZ payload needs {ty} × {n}", acc["type"], acc["count"]),
            }),
            Some(_) => {}
        }
    }
    let extra: Vec<&String> = names.iter().filter(|k| k.contains("SH_DEGREE_") && !expect.iter().any(|e| &e.0 == *k)).collect();
    if !extra.is_empty() {
        out.push(Violation {
            rule: "sh-set",
            primitive: Some(at),
            message: format!("{} beyond the payload's SH degree {degree}", extra.len()),
        });
    }
    let f = |v: Vec<f32>| Some(v.into_iter().map(f64::from).collect::<Vec<f64>>());
    let mut sh = sh.into_iter();
    let dc = sh.next().and_then(f);
    let values = vec![f(pos), f(rot), f(scl), f(opa), dc];
    let rest: Vec<Vec<f64>> = sh.filter_map(f).collect();
    check_values(doc, a, &values, &rest, at, out);
}

/// The value rules on a primitive's attributes (POSITION, ROTATION, SCALE, OPACITY, the DC term
/// and the higher SH coefficients).
fn check_values(doc: &Document, a: &Value, values: &Values, sh_vals: &[Vec<f64>], at: (usize, usize), out: &mut Vec<Violation>) {
    let mut v = |rule: &'static str, message: String| out.push(Violation { rule, primitive: Some(at), message });
    let report = |what: &str, hit: Option<(usize, usize)>, total: usize| {
        hit.map(|(count, first)| format!("{count} of {total} splats {what} (the first is splat {first})"))
    };
    if let Some(p) = &values[0] {
        let n = p.len() / 3;
        if let Some(m) = report("have a non-finite position", first_bad(p, 3, |e| e.iter().any(|x| !x.is_finite())), n) {
            v("position-finite", m);
        }
        let acc = a.get("POSITION").and_then(Value::as_u64).and_then(|i| doc.json["accessors"].get(i as usize));
        // Bounds are of the stored values: integers for a quantized accessor, which `p` holds normalized.
        let unit = match acc.map(|x| (x["normalized"].as_bool().unwrap_or(false), x["componentType"].as_u64())) {
            Some((true, Some(5120))) => 127.0,
            Some((true, Some(5121))) => 255.0,
            Some((true, Some(5122))) => 32767.0,
            Some((true, Some(5123))) => 65535.0,
            _ => 1.0,
        };
        let bound =
            |k: &str| acc.and_then(|x| x[k].as_array()).map(|b| b.iter().filter_map(Value::as_f64).map(|v| v / unit).collect::<Vec<f64>>());
        match (bound("min"), bound("max")) {
            (Some(lo), Some(hi)) if lo.len() == 3 && hi.len() == 3 => {
                // Bounds are stored as decimal text: a little slack for their rounding.
                let tol = |b: f64| 1e-6 * b.abs().max(1e-3);
                let outside = first_bad(p, 3, |e| (0..3).any(|c| e[c] < lo[c] - tol(lo[c]) || e[c] > hi[c] + tol(hi[c])));
                if let Some(m) = report("lie outside POSITION's min/max", outside, n) {
                    v("position-bounds", m);
                }
            }
            _ => v("position-bounds", "POSITION has no min and max of 3 numbers (glTF requires them)".into()),
        }
    }
    if let Some(q) = &values[1] {
        let n = q.len() / 4;
        let acc = a.get(format!("{EXT}:ROTATION")).and_then(Value::as_u64).and_then(|i| doc.json["accessors"].get(i as usize));
        let tol = match acc.and_then(|x| x["componentType"].as_u64()) {
            Some(5120) | Some(5121) => 4.0 / 127.0,
            Some(5122) | Some(5123) => 4.0 / 32767.0,
            _ => 1e-3,
        };
        let bad = first_bad(q, 4, |e| {
            let len = e.iter().map(|x| x * x).sum::<f64>().sqrt();
            !((len - 1.0).abs() <= tol)
        });
        if let Some(m) = report(&format!("have a rotation that is not a unit quaternion (|‖q‖ − 1| > {tol:.0e})"), bad, n) {
            v("rotation-unit", m);
        }
    }
    if let Some(s) = &values[2] {
        let n = s.len() / 3;
        let bad = first_bad(s, 3, |e| e.iter().any(|x| !(*x > 0.0 && x.is_finite())));
        if let Some(m) = report("have a scale that is not positive and finite (scales are linear, not logarithmic)", bad, n) {
            v("scale-positive", m);
        }
    }
    if let Some(o) = &values[3] {
        let bad = first_bad(o, 1, |e| !(0.0..=1.0).contains(&e[0]));
        if let Some(m) = report("have an opacity outside [0, 1] (opacities are linear, not logits)", bad, o.len()) {
            v("opacity-range", m);
        }
    }
    let dc = values[4].iter();
    for c in dc.chain(sh_vals) {
        if let Some(m) = report("have a non-finite SH coefficient", first_bad(c, 3, |e| e.iter().any(|x| !x.is_finite())), c.len() / 3) {
            v("sh-finite", m);
            break;
        }
    }
}
