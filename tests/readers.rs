//! Capture readers and writers on the real files in ../shared/data/splats.

mod common;
use common::*;
use gtex::formats::{self, ply};

#[test]
fn counts_and_degrees_match_the_data_readme() {
    for &(name, count, degree) in CAPTURES {
        let (s, _) = formats::read_splats(&splat_file(name)).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.len(), count, "{name}");
        assert_eq!(s.sh.degree, degree, "{name}");
        s.check().unwrap_or_else(|e| panic!("{name}: {e}"));
    }
}

#[test]
fn info_json_reports_count_and_degree() {
    for &(name, count, degree) in CAPTURES {
        let out = gtex().args(["info", "--json"]).arg(splat_file(name)).output().unwrap();
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["kind"], "splats");
        assert_eq!(v["count"], count, "{name}");
        assert_eq!(v["sh_degree"], degree, "{name}");
        let (lo, hi) = (v["bbox_min"].as_array().unwrap(), v["bbox_max"].as_array().unwrap());
        for k in 0..3 {
            assert!(lo[k].as_f64().unwrap() <= hi[k].as_f64().unwrap());
        }
    }
}

#[test]
fn reader_quirks_on_real_files() {
    // Unnormalised quaternions are normalised and counted.
    let (s, r) = formats::read_splats(&splat_file("lod5_tile_0.ply")).unwrap();
    assert_eq!(r.normalized_rotations, 111);
    assert!(s.rotations.iter().all(|q| (q.length() - 1.0).abs() < 1e-6));
    // Log scales down to −20.8 (lod4) stay positive and finite.
    let (s, _) = formats::read_splats(&splat_file("lod4_tile_0.ply")).unwrap();
    assert!(s.scales.iter().all(|v| v.min_element() > 0.0 && v.is_finite()));
    assert!(s.stats().scale_min < 1e-9);
    // Non-INRIA column order: read by name. The flowers scene's first f_dc must be a colour,
    // not a rotation component.
    let (f, _) = formats::read_splats(&splat_file("flowers_scene_lod3_sog2ply.ply")).unwrap();
    assert!(f.normals.is_none());
    let bytes = std::fs::read(splat_file("flowers_scene_lod3_sog2ply.ply")).unwrap();
    let h = ply::parse_header(&bytes).unwrap();
    let t = ply::read_tables(&bytes, &h, &|n| n == "vertex").unwrap().pop().unwrap().1;
    assert_eq!(t.scalar("f_dc_1").unwrap().get(7) as f32, f.sh.of(7)[0][1]);
    assert_eq!(t.scalar("x").unwrap().get(7) as f32, f.positions[7].x);
    // Compressed PLY alpha of 1.0 (logit +inf) is kept as opacity 1 and counted.
    let (_, r) = formats::read_splats(&splat_file("guitar.compressed.ply")).unwrap();
    assert!(r.clamped_opacity > 0);
}

fn vertex_table(path: &std::path::Path) -> ply::Table {
    let bytes = std::fs::read(path).unwrap();
    let h = ply::parse_header(&bytes).unwrap();
    ply::read_tables(&bytes, &h, &|n| n == "vertex").unwrap().pop().unwrap().1
}

fn f32_bits(t: &ply::Table, name: &str) -> Vec<u32> {
    t.scalar(name).unwrap().to_f32().iter().map(|v| v.to_bits()).collect()
}

/// PLY → PLY keeps every float field bit-exact: all of them once the file is canonical (unit
/// quaternions, finite logits) and, on the first conversion of raw trainer output, every field
/// the reader does not have to normalise.
#[test]
fn ply_to_ply_is_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["lawn_patch_tiny_5cm.ply", "lawn_patch_A_15cm.ply", "flowers_scene_lod3_sog2ply.ply", "lod4_tile_0.ply", "lod5_tile_0.ply"]
    {
        let src = splat_file(name);
        let a = dir.path().join("a.ply");
        let b = dir.path().join("b.ply");
        let (s, r) = formats::read_splats(&src).unwrap();
        formats::write_splats(&a, &s, &Default::default()).unwrap();
        let (s2, _) = formats::read_splats(&a).unwrap();
        formats::write_splats(&b, &s2, &Default::default()).unwrap();
        let (t0, t1, t2) = (vertex_table(&src), vertex_table(&a), vertex_table(&b));
        for (prop, _) in &t0.scalars {
            let first = f32_bits(&t0, prop) == f32_bits(&t1, prop);
            let expect_first = !(prop.starts_with("rot_") && r.normalized_rotations > 0);
            if expect_first {
                assert!(first, "{name}: '{prop}' changed on the first PLY → PLY conversion");
            }
            assert_eq!(f32_bits(&t1, prop), f32_bits(&t2, prop), "{name}: '{prop}' not stable on the second conversion");
        }
        // Normals: INRIA PLY always carries nx, ny, nz (zeros where the input had none).
        let (mut s, mut s2) = (s, s2);
        if s.normals.is_none() {
            assert!(s2.normals.as_ref().unwrap().iter().all(|n| *n == glam::Vec3::ZERO));
            s2.normals = None;
        }
        s.extra.sort_by(|a, b| a.name.cmp(&b.name));
        s2.extra.sort_by(|a, b| a.name.cmp(&b.name));
        assert!(s == s2, "{name}: splats differ after a PLY round trip");
    }
}

#[test]
fn convert_compressed_and_spz_to_ply() {
    let dir = tempfile::tempdir().unwrap();
    for name in ["biker.spz", "guitar.compressed.ply"] {
        let out = dir.path().join(format!("{name}.ply"));
        let st = gtex().arg("convert").arg(splat_file(name)).arg(&out).arg("-q").status().unwrap();
        assert!(st.success(), "{name}");
        let (orig, _) = formats::read_splats(&splat_file(name)).unwrap();
        let (back, _) = formats::read_splats(&out).unwrap();
        assert_eq!(back.len(), orig.len());
        back.check().unwrap();
        assert!(back.rotations.iter().all(|q| (q.length() - 1.0).abs() < 1e-5));
        for i in 0..orig.len() {
            assert_eq!(back.positions[i], orig.positions[i]);
            // Opacity 1.0 (logit +inf) comes back as sigmoid(20).
            assert!((back.opacities[i] - orig.opacities[i]).abs() < 1e-7, "{name} {i}: {} vs {}", back.opacities[i], orig.opacities[i]);
            assert!(((back.scales[i] - orig.scales[i]) / orig.scales[i]).abs().max_element() < 1e-5);
            assert!(back.rotations[i].dot(orig.rotations[i]).abs() > 1.0 - 1e-6);
            assert_eq!(back.sh.of(i), orig.sh.of(i));
        }
    }
}

/// Writes `t` (all scalar columns, as float) as an ASCII or big-endian PLY with its properties
/// in reverse order, to check that readers go by name and decode every encoding the same.
fn write_variant(t: &ply::Table, ascii: bool) -> Vec<u8> {
    let mut out = String::from("ply\n");
    out += if ascii { "format ascii 1.0\n" } else { "format binary_big_endian 1.0\n" };
    out += &format!("comment test variant\nelement vertex {}\n", t.count);
    let cols: Vec<_> = t.scalars.iter().rev().collect();
    for (n, _) in &cols {
        out += &format!("property float {n}\n");
    }
    out += "end_header\n";
    let mut bytes = out.into_bytes();
    for r in 0..t.count {
        let row: Vec<f32> = cols.iter().map(|(_, c)| c.get(r) as f32).collect();
        if ascii {
            let line: Vec<String> = row.iter().map(|v| format!("{v:?}")).collect();
            bytes.extend(line.join(" ").bytes());
            bytes.push(b'\n');
        } else {
            for v in row {
                bytes.extend(v.to_be_bytes());
            }
        }
    }
    bytes
}

#[test]
fn ascii_big_endian_and_reordered_ply_decode_identically() {
    let src = splat_file("lawn_patch_tiny_5cm.ply");
    let (reference, _) = formats::read_splats(&src).unwrap();
    let t = vertex_table(&src);
    let dir = tempfile::tempdir().unwrap();
    for ascii in [true, false] {
        let p = dir.path().join(if ascii { "ascii.ply" } else { "be.ply" });
        std::fs::write(&p, write_variant(&t, ascii)).unwrap();
        let (s, _) = formats::read_splats(&p).unwrap();
        assert!(s == reference, "ascii = {ascii}");
    }
}

#[test]
fn zero_quaternion_is_an_error_with_its_index() {
    let src = splat_file("lawn_patch_tiny_5cm.ply");
    let (mut s, _) = formats::read_splats(&src).unwrap();
    s.rotations[5] = glam::Quat::from_xyzw(0.0, 0.0, 0.0, 0.0);
    let mut bytes = Vec::new();
    ply::write_inria(&s, &mut bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("zero.ply");
    std::fs::write(&p, bytes).unwrap();
    let err = formats::read_splats(&p).unwrap_err().to_string();
    assert!(err.contains("splat 5") && err.contains("zero.ply"), "{err}");
}

#[test]
fn infinite_logits_clamp_and_warn() {
    let (mut s, _) = formats::read_splats(&splat_file("lod5_tile_0.ply")).unwrap();
    s.opacities[0] = 1.0;
    s.opacities[1] = 0.0;
    let mut bytes = Vec::new();
    ply::write_inria(&s, &mut bytes).unwrap();
    // Replace the written (clamped) logits by real infinities.
    let text_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let h = ply::parse_header(&bytes).unwrap();
    let el = h.element("vertex").unwrap();
    let idx = el.props.iter().position(|p| p.name == "opacity").unwrap();
    let row = el.props.len() * 4;
    for (r, v) in [(0usize, f32::INFINITY), (1, f32::NEG_INFINITY)] {
        let o = text_end + r * row + idx * 4;
        bytes[o..o + 4].copy_from_slice(&v.to_le_bytes());
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("inf.ply");
    std::fs::write(&p, bytes).unwrap();
    let (back, r) = formats::read_splats(&p).unwrap();
    assert_eq!(r.clamped_opacity, 2);
    assert_eq!(r.warnings.len(), 1, "one warning for the clamp: {:?}", r.warnings);
    assert!(back.opacities[0] > 0.999_99 && back.opacities[1] < 1e-8);
    let out = gtex().arg("info").arg(&p).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(stderr.matches("warning").count(), 1, "warn once: {stderr}");
}

#[test]
fn texture_space_ply_keeps_latents() {
    // The reference code's texture-space PLY: a fixed grid in [-1, 1]³ with latent_0..7.
    let (res, layers) = (4usize, 2usize);
    let n = res * res * layers;
    let mut s = gtex::Splats::with_capacity(n, 3);
    s.sh = gtex::Sh::zeros(3, n);
    for i in 0..res {
        for j in 0..res {
            for l in 0..layers {
                let c = |k: usize, m: usize| (k as f32 + 0.5) * 2.0 / m as f32 - 1.0;
                s.positions.push(glam::Vec3::new(c(j, res), c(i, res), c(l, layers)));
                s.scales.push(glam::DVec3::splat(1.0 / 512.0));
                s.rotations.push(glam::Quat::IDENTITY);
                s.opacities.push(0.5);
            }
        }
    }
    s.normals = Some(vec![glam::Vec3::Z; n]);
    for k in 0..8 {
        s.extra.push(gtex::core::splats::Column { name: format!("latent_{k}"), values: (0..n).map(|g| (g * 8 + k) as f32).collect() });
    }
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("point_cloud.ply");
    formats::write_splats(&p, &s, &Default::default()).unwrap();
    let (back, _) = formats::read_splats(&p).unwrap();
    assert_eq!(back.extra.len(), 8);
    assert_eq!(back.column("latent_3").unwrap()[5], (5 * 8 + 3) as f32);
    assert_eq!(back.positions, s.positions);
    assert_eq!(back.normals, s.normals);
    assert!(back.extra == s.extra);
    for i in 0..n {
        assert!(((back.scales[i] - s.scales[i]) / s.scales[i]).abs().max_element() < 1e-7);
        assert!((back.opacities[i] - 0.5).abs() < 1e-7);
    }
}

#[test]
fn spz_versions_2_3_4_round_trip_within_quantisation() {
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    use formats::spz::{ShBits, SpzOptions};
    for (version, sh_bits) in [(2u32, ShBits::FULL), (3, ShBits::FULL), (4, ShBits::FULL), (3, ShBits::default()), (4, ShBits::default())] {
        let bytes = formats::spz::encode(&s, &SpzOptions { version, sh_bits }).unwrap();
        let p = dir.path().join(format!("v{version}.spz"));
        std::fs::write(&p, &bytes).unwrap();
        let (back, r) = formats::read_splats(&p).unwrap();
        assert_eq!(r.version, Some(version));
        assert_eq!(back.len(), s.len());
        assert_eq!(back.sh.degree, 2);
        for i in 0..s.len() {
            assert!((back.positions[i] - s.positions[i]).abs().max_element() <= 0.5 / 4096.0 + 1e-6);
            assert!((back.opacities[i] - s.opacities[i]).abs() <= 0.5 / 255.0 + 1e-6);
            let _ = r.clamped_opacity;
            // SPZ's log-scale range is [-10, 5.94]: smaller scales clamp to e^-10.
            let want = s.scales[i].to_array().map(|v| v.ln().clamp(-10.0, 5.9375));
            let rel: Vec<f64> = (0..3).map(|k| (back.scales[i][k].ln() - want[k]).abs()).collect();
            assert!(rel.iter().all(|&d| d <= 1.0 / 32.0 + 1e-4), "scale {i}: {rel:?}");
            let tol = if version == 2 { 0.02 } else { 0.005 };
            assert!(back.rotations[i].dot(s.rotations[i]).abs() > 1.0 - tol, "rotation {i}");
            for (k, (a, b)) in back.sh.of(i).iter().zip(s.sh.of(i)).enumerate() {
                // Half a step of the grid: the DC to 8 bits of its ±3.33 range, degree 1 to
                // sh_bits.first and degrees 2–3 to sh_bits.rest bits of ±1.
                let bits = if k <= 3 { sh_bits.first } else { sh_bits.rest };
                for c in 0..3 {
                    let dc_or_rest = if k == 0 { 0.5 / 255.0 / 0.15 } else { 0.5 * (1u32 << (8 - bits)) as f32 / 128.0 };
                    let clamp = b[c].clamp(-3.3, 3.3);
                    assert!((a[c] - clamp).abs() <= dc_or_rest + 1e-5 || b[c].abs() > 0.99, "sh {i}: {a:?} vs {b:?}");
                }
            }
        }
    }
}

/// Decoded values of a few splats per file against an independent decoder (issue 12, item 14).
///
/// How the numbers were obtained: PlayCanvas `@playcanvas/splat-transform` 2.7.1 (npm; its own
/// JavaScript compressed-PLY decoder, and Niantic's SPZ library 0.2.2 compiled to WASM for SPZ)
/// converted each file to an INRIA PLY (`npx splat-transform -w IN OUT.ply`); the SPZ file was also
/// decoded by `@adobe/spz` 0.2.2 with no coordinate conversion (splat-transform flips y, z, qy, qz
/// into RDF; gtex keeps SPZ values as stored), and both were cross-checked on every splat by a
/// from-scratch numpy decoder written from the format descriptions. Splats 0, 1, n/2 and n−1, as
/// (x, y, z, f_dc 0..2, opacity logit, log scale 0..2, rot w, x, y, z), float32 values.
#[test]
fn decoded_values_match_an_independent_decoder() {
    type Row = [f64; 14];
    let guitar: [(usize, Row); 4] = [
        (
            0,
            [
                -0.4724908471107483,
                -4.07820463180542,
                -0.16634589433670044,
                0.1326712965965271,
                -0.8460118174552917,
                -1.5064527988433838,
                0.7646061182022095,
                -8.7986421585083,
                -5.232892990112305,
                -5.725710391998291,
                0.7951075434684753,
                0.5771594643592834,
                -0.04631100222468376,
                -0.18040554225444794,
            ],
        ),
        (
            1,
            [
                -0.46665990352630615,
                -4.089248180389404,
                -0.1735432744026184,
                0.17242121696472168,
                -0.9299141764640808,
                -1.7785965204238892,
                -0.29225873947143555,
                -5.587366580963135,
                -7.277074813842773,
                -4.94834041595459,
                0.6602340936660767,
                0.6158671975135803,
                0.28546929359436035,
                0.32141217589378357,
            ],
        ),
        (
            45427,
            [
                0.49666833877563477,
                -0.9748906493186951,
                0.06211182475090027,
                0.48061808943748474,
                0.7724671363830566,
                1.1806691884994507,
                2.092745542526245,
                -6.544104099273682,
                -6.1523213386535645,
                -5.2105255126953125,
                0.39468032121658325,
                0.8233709335327148,
                0.4057396650314331,
                -0.040781330317258835,
            ],
        ),
        (
            90853,
            [
                0.4553929269313812,
                -0.6415753364562988,
                0.7538047432899475,
                -0.9081723690032959,
                -1.06472909450531,
                -1.0610977411270142,
                -2.1756255626678467,
                -11.707035064697266,
                -3.780728340148926,
                -5.10838508605957,
                0.6283089518547058,
                0.7114118933677673,
                -0.2177308201789856,
                -0.22740775346755981,
            ],
        ),
    ];
    let biker: [(usize, Row); 4] = [
        (
            0,
            [
                -0.1044921875,
                2.387939453125,
                0.36083984375,
                0.535947859287262,
                0.5098040699958801,
                0.5620916485786438,
                -2.577688217163086,
                -6.0625,
                -4.1875,
                -7.0625,
                -0.4607956111431122,
                0.062269676476716995,
                0.8850421905517578,
                0.02214032970368862,
            ],
        ),
        (
            1,
            [
                -0.1044921875,
                2.401123046875,
                0.35546875,
                0.6405230164527893,
                0.6405230164527893,
                0.6666668057441711,
                -2.7725887298583984,
                -6.3125,
                -3.4375,
                -7.125,
                -0.5369029641151428,
                0.08164246380329132,
                0.8390272855758667,
                -0.03321049362421036,
            ],
        ),
        (
            76373,
            [
                0.197509765625,
                1.392333984375,
                0.200439453125,
                -1.450980305671692,
                -1.4771240949630737,
                -1.503267765045166,
                -3.0992729663848877,
                -5.3125,
                -3.9375,
                -7.875,
                0.9308179616928101,
                0.09963148087263107,
                0.3099646270275116,
                -0.16605247557163239,
            ],
        ),
        (
            152745,
            [
                0.167236328125,
                0.60302734375,
                -0.328857421875,
                1.1111111640930176,
                1.0849673748016357,
                1.058823585510254,
                -2.8457396030426025,
                -5.75,
                -4.8125,
                -7.625,
                0.9982540607452393,
                0.040129344910383224,
                0.041513118892908096,
                -0.012453935109078884,
            ],
        ),
    ];
    for (name, n, rows) in [("guitar.compressed.ply", 90854, guitar), ("biker.spz", 152746, biker)] {
        let (s, _) = formats::read_splats(&splat_file(name)).unwrap();
        assert_eq!(s.len(), n, "{name}");
        for (i, r) in rows {
            let close = |what: &str, ours: f64, theirs: f64, tol: f64| {
                assert!((ours - theirs).abs() <= tol * theirs.abs().max(1.0), "{name} splat {i} {what}: gtex {ours}, reference {theirs}");
            };
            let p = s.positions[i];
            for (k, (ours, theirs)) in [p.x, p.y, p.z].into_iter().zip(&r[0..3]).enumerate() {
                close(&format!("position {k}"), ours as f64, *theirs, 1e-7);
            }
            let dc = s.sh.of(i)[0];
            for k in 0..3 {
                close(&format!("f_dc_{k}"), dc[k] as f64, r[3 + k], 1e-6);
            }
            close("opacity logit", gtex::core::convention::opacity_logit(s.opacities[i]) as f64, r[6], 1e-5);
            let sc = s.scales[i];
            for (k, v) in [sc.x, sc.y, sc.z].into_iter().enumerate() {
                close(&format!("log scale {k}"), v.ln(), r[7 + k], 1e-6);
            }
            // gtex normalises quaternions on reading; the reference's are unit to within 5e-8.
            let q = s.rotations[i];
            let norm = (r[10] * r[10] + r[11] * r[11] + r[12] * r[12] + r[13] * r[13]).sqrt();
            for (k, (ours, theirs)) in [q.w, q.x, q.y, q.z].into_iter().zip(&r[10..14]).enumerate() {
                close(&format!("rot {k}"), ours as f64, theirs / norm, 1e-6);
            }
        }
    }
}
