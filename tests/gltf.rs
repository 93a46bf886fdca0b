//! glTF export with KHR_gaussian_splatting, read back by gtex's own reader.

mod common;
use common::*;
use gtex::formats;

#[test]
fn float_glb_round_trip_is_bit_exact_on_every_capture() {
    let dir = tempfile::tempdir().unwrap();
    for &(name, count, degree) in CAPTURES {
        let (s, _) = formats::read_splats(&splat_file(name)).unwrap();
        let p = dir.path().join(format!("{name}.glb"));
        formats::write_splats(&p, &s, &Default::default()).unwrap();
        let (back, r) = formats::read_splats(&p).unwrap();
        assert_eq!(r.format, Some(formats::Format::Glb));
        assert_eq!((back.len(), back.sh.degree), (count, degree), "{name}");
        assert_eq!(back.positions, s.positions, "{name}");
        assert_eq!(back.rotations, s.rotations, "{name}");
        assert!(back.sh == s.sh, "{name}: SH differ");
        for i in 0..s.len() {
            assert_eq!(back.scales[i].as_vec3(), s.scales[i].as_vec3(), "{name} {i}");
            assert_eq!(back.opacities[i] as f32, s.opacities[i] as f32, "{name} {i}");
        }
    }
}

#[test]
fn glb_structure_follows_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("lawn.glb");
    let res = gtex().arg("convert").arg(splat_file("lod4_tile_0.ply")).arg(&p).arg("-q").status().unwrap();
    assert!(res.success());
    let bytes = std::fs::read(&p).unwrap();
    let (doc, bin) = gtex::formats::gltf::container::parse(&bytes).unwrap();
    assert_eq!(doc["extensionsUsed"][0], "KHR_gaussian_splatting");
    assert!(doc.get("extensionsRequired").is_none());
    let prim = &doc["meshes"][0]["primitives"][0];
    assert_eq!(prim["mode"], 0);
    assert_eq!(prim["extensions"]["KHR_gaussian_splatting"]["kernel"], "ellipse");
    assert_eq!(prim["extensions"]["KHR_gaussian_splatting"]["colorSpace"], "srgb_rec709_display");
    let a = &prim["attributes"];
    for k in ["POSITION", "COLOR_0", "KHR_gaussian_splatting:ROTATION", "KHR_gaussian_splatting:SCALE", "KHR_gaussian_splatting:OPACITY"] {
        assert!(a[k].is_u64(), "missing {k}");
    }
    for l in 0..=3 {
        for m in 0..(2 * l + 1) {
            assert!(a[format!("KHR_gaussian_splatting:SH_DEGREE_{l}_COEF_{m}")].is_u64(), "degree {l} coef {m}");
        }
    }
    let pos = &doc["accessors"][a["POSITION"].as_u64().unwrap() as usize];
    assert!(pos["min"].is_array() && pos["max"].is_array());
    assert_eq!(pos["count"], 489);
    assert_eq!(bin.len() % 4, 0);
    // Truncated GLBs are refused with one line.
    let cut = dir.path().join("cut.glb");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = formats::read(&cut).unwrap_err().to_string();
    assert!(e.contains("cut.glb") && !e.contains('\n'), "{e}");
}

#[test]
fn bake_to_glb_carries_the_base_mesh() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("box.glb");
    let res = gtex()
        .arg("bake")
        .arg("--texture")
        .arg(splat_file("lod5_tile_0.ply"))
        .arg("--mesh")
        .arg(data().join("meshes/BoxTextured.glb"))
        .arg("-o")
        .arg(&out)
        .args(["--texel-size", "0.1", "--json"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    let (s, _) = formats::read_splats(&out).unwrap();
    assert_eq!(s.len() as u64, v["gaussians"].as_u64().unwrap());
    let (m, _) = gtex::mesh::load(&out).unwrap();
    assert_eq!(m.triangles.len(), 12, "the base mesh is in the GLB beside the splats");
}

#[test]
fn renders_of_the_glb_and_its_source_agree() {
    // The float path is bit-exact, so the same camera gives the same image (PSNR reported as 100).
    let dir = tempfile::tempdir().unwrap();
    for name in ["lawn_patch_tiny_5cm.ply", "guitar.compressed.ply"] {
        let glb = dir.path().join("x.glb");
        assert!(gtex().arg("convert").arg(splat_file(name)).arg(&glb).arg("-q").status().unwrap().success());
        let s = compare_renders(&splat_file(name), &glb, &["--width", "96", "--camera", "orbit:40,30"], dir.path());
        assert_eq!(s["psnr"].as_f64(), Some(100.0), "{name}: {s}");
    }
}

#[test]
fn sh_degree_and_axes_options() {
    let dir = tempfile::tempdir().unwrap();
    let (g0, gz) = (dir.path().join("d0.glb"), dir.path().join("z.glb"));
    assert!(gtex().arg("convert").arg(splat_file("lod5_tile_0.ply")).arg(&g0).args(["--sh-degree", "0", "-q"]).status().unwrap().success());
    let (s0, _) = formats::read_splats(&g0).unwrap();
    assert_eq!(s0.sh.degree, 0);
    assert!(gtex()
        .arg("convert")
        .arg(splat_file("lod5_tile_0.ply"))
        .arg(&gz)
        .args(["--axes", "rdf-to-gltf", "-q"])
        .status()
        .unwrap()
        .success());
    let (orig, _) = formats::read_splats(&splat_file("lod5_tile_0.ply")).unwrap();
    let (z, _) = formats::read_splats(&gz).unwrap();
    // 180° about Z: (x, y, z) → (−x, −y, z).
    for i in 0..orig.len() {
        let (p, q) = (orig.positions[i], z.positions[i]);
        assert!((q - glam::Vec3::new(-p.x, -p.y, p.z)).abs().max_element() < 1e-5);
    }
    // Covariances turn with the frame (Σ' = R Σ Rᵀ), and the view-dependent colour seen along a
    // direction d in the capture is the colour seen along R·d in glTF (issue 12, item 16).
    assert!(orig.sh.degree >= 1, "the check needs view-dependent colour");
    let r = glam::DMat3::from_diagonal(glam::DVec3::new(-1.0, -1.0, 1.0));
    let dirs = [[0.0f32, 0.0, 1.0], [0.6, 0.0, 0.8], [0.0, -0.6, 0.8], [0.48, 0.36, -0.8], [-1.0, 0.0, 0.0]];
    let (mut worst_cov, mut worst_colour) = (0.0f64, 0.0f32);
    for i in 0..orig.len() {
        let c0 = gtex::core::splats::covariance(orig.rotations[i], orig.scales[i]);
        let c1 = gtex::core::splats::covariance(z.rotations[i], z.scales[i]);
        let want = r * c0 * r.transpose();
        let scale = c0.to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
        let d = (c1 - want).to_cols_array().iter().fold(0.0f64, |m, v| m.max(v.abs())) / scale;
        worst_cov = worst_cov.max(d);
        for dir in dirs {
            let turned = (r * glam::DVec3::from_array(dir.map(|v| v as f64))).as_vec3().to_array();
            let a = gtex::core::sh::eval(orig.sh.of(i), dir);
            let b = gtex::core::sh::eval(z.sh.of(i), turned);
            worst_colour = worst_colour.max((0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max));
        }
    }
    assert!(worst_cov < 1e-5, "covariance off by {worst_cov} (relative)");
    assert!(worst_colour < 1e-4, "SH colour off by {worst_colour}");
    let res = gtex()
        .arg("convert")
        .arg(splat_file("lod5_tile_0.ply"))
        .arg(dir.path().join("bad.glb"))
        .args(["--sh-degree", "7"])
        .output()
        .unwrap();
    assert_eq!(res.status.code(), Some(1));
    assert!(!dir.path().join("bad.glb").exists());
}

#[test]
fn bake_glb_carries_the_unbaked_texture_in_gtex_gaussian_texture() {
    let dir = tempfile::tempdir().unwrap();
    let (s, _) = formats::read_splats(&splat_file("lod4_tile_0.ply")).unwrap();
    let tex = gtex::texturize::texturize(&s, &Default::default()).unwrap().texture;
    let texp = dir.path().join("sun.gtex.exr");
    formats::write_texture(&texp, &tex, Default::default()).unwrap();
    let out = dir.path().join("box.glb");
    let res = gtex()
        .arg("bake")
        .arg("--texture")
        .arg(&texp)
        .arg("--mesh")
        .arg(data().join("meshes/BoxTextured.glb"))
        .arg("-o")
        .arg(&out)
        .args(["--texel-size", "0.1", "--seed", "9", "--method", "autocov", "--json"])
        .output()
        .unwrap();
    assert!(res.status.success(), "{}", String::from_utf8_lossy(&res.stderr));
    let v: serde_json::Value = serde_json::from_slice(&res.stdout).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let (doc, _) = gtex::formats::gltf::container::parse(&bytes).unwrap();
    let used: Vec<&str> = doc["extensionsUsed"].as_array().unwrap().iter().filter_map(|x| x.as_str()).collect();
    assert!(used.contains(&"GTEX_gaussian_texture") && doc.get("extensionsRequired").is_none());
    let gtex::formats::gltf::TextureExtensionData {
        texture: back,
        synthesis: params,
        resolution: res_uv,
        texel_size: texel,
        min_opacity,
        tex_coord,
    } = gtex::formats::gltf::read_texture_extension(&bytes).unwrap().unwrap();
    // The bake aligned the charts: the coordinates it synthesized at are the base mesh's TEXCOORD_1.
    assert_eq!(tex_coord, 1);
    let base = &doc["meshes"][1]["primitives"][0]["attributes"];
    assert!(base.get("TEXCOORD_0").is_some() && base.get("TEXCOORD_1").is_some(), "{base}");
    assert!(back.offsets == tex.offsets && back.scales == tex.scales && back.rotations == tex.rotations && back.opacities == tex.opacities);
    // The exemplar is sparse: the occupied texels only, named by "occupied".
    let x = &doc["extensions"]["GTEX_gaussian_texture"]["exemplar"];
    let occupied = tex.opacities.iter().filter(|&&o| o > 0.0).count();
    assert!(occupied < tex.texel_count());
    assert_eq!(doc["accessors"][x["occupied"].as_u64().unwrap() as usize]["count"].as_u64().unwrap() as usize, occupied);
    assert_eq!(doc["accessors"][x["offsets"].as_u64().unwrap() as usize]["count"].as_u64().unwrap() as usize, occupied);
    assert!(back.appearance == tex.appearance);
    assert_eq!((params.method, params.seed), (gtex::synth::Method::Autocov, 9));
    assert_eq!(res_uv as u64, v["resolution"].as_u64().unwrap());
    assert!((texel - 0.1).abs() < 1e-12);
    assert_eq!(min_opacity, 1.0 / 255.0, "the bake's default cut travels with it");
    // Re-synthesizing from the extension (at the base mesh's TEXCOORD_1, as the run-time path
    // reads it) reproduces the bake exactly.
    let live = gtex::pipeline::read_live(&out).unwrap();
    let opt = live.bake_options();
    assert!(!opt.align_charts && opt.texel_size == Some(texel) && opt.synth == params);
    let (again, _) = gtex::bake::bake(&live.mesh, &back, &opt).unwrap();
    let (baked, _) = formats::read_splats(&out).unwrap();
    assert_eq!(again.len(), baked.len());
    assert_eq!(again.positions, baked.positions);
}

#[test]
fn gltf_with_external_bin_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("lawn.gltf");
    let (s, _) = formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    formats::write_splats(&p, &s, &Default::default()).unwrap();
    assert!(dir.path().join("lawn.bin").exists());
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    assert_eq!(doc["buffers"][0]["uri"], "lawn.bin");
    let (back, _) = formats::read_splats(&p).unwrap();
    assert_eq!(back.positions, s.positions);
    assert!(back.sh == s.sh);
    // A missing .bin is a one-line error naming it.
    std::fs::remove_file(dir.path().join("lawn.bin")).unwrap();
    let e = formats::read(&p).unwrap_err().to_string();
    assert!(e.contains("lawn.bin") && !e.contains('\n'), "{e}");
}

#[test]
fn quantized_export_is_smaller_and_renders_close_to_float() {
    let dir = tempfile::tempdir().unwrap();
    let (f, q) = (dir.path().join("f.glb"), dir.path().join("q.glb"));
    let src = splat_file("lawn_patch_tiny_5cm.ply");
    assert!(gtex().arg("convert").arg(&src).arg(&f).arg("-q").status().unwrap().success());
    assert!(gtex().arg("convert").arg(&src).arg(&q).args(["--quantize", "-q"]).status().unwrap().success());
    // SH degree 2 (27 of its 42 floats stay float: the extension allows no other SH type), 0.86×.
    let ratio = std::fs::metadata(&q).unwrap().len() as f64 / std::fs::metadata(&f).unwrap().len() as f64;
    assert!(ratio < 0.87, "{ratio}");
    let s = compare_renders(&f, &q, &["--width", "128"], dir.path());
    assert!(s["psnr"].as_f64().unwrap() > 55.0, "{s} (measured 65.2 dB on these 8-bit PNG renders)");
    // KHR_mesh_quantization: required, positions as normalized shorts dequantized by the splat node.
    let doc = gtex::formats::gltf::Document::from_glb(&std::fs::read(&q).unwrap()).unwrap();
    assert_eq!(doc.json["extensionsRequired"], serde_json::json!(["KHR_mesh_quantization"]));
    let node = &doc.json["nodes"][0];
    assert!(node["scale"][0].as_f64().unwrap() > 0.0 && node["translation"].is_array(), "{node}");
    let acc = |name: &str| &doc.json["accessors"][doc.json["meshes"][0]["primitives"][0]["attributes"][name].as_u64().unwrap() as usize];
    assert_eq!((acc("POSITION")["componentType"].as_u64(), acc("POSITION")["normalized"].as_bool()), (Some(5122), Some(true)));
    assert_eq!(acc("KHR_gaussian_splatting:SCALE")["componentType"].as_u64(), Some(5123));
    assert_eq!(acc("KHR_gaussian_splatting:SH_DEGREE_1_COEF_0")["componentType"].as_u64(), Some(5126));
    // Read back in the world: positions within one step of the cube's half side.
    let ((a, _), (b, _)) = (formats::read_splats(&f).unwrap(), formats::read_splats(&q).unwrap());
    let step = node["scale"][0].as_f64().unwrap() / 32767.0;
    let worst = a.positions.iter().zip(&b.positions).map(|(x, y)| (*x - *y).abs().max_element() as f64).fold(0.0, f64::max);
    assert!(worst <= step, "{worst} > {step}");
}

#[test]
fn a_bake_renders_the_same_from_glb_and_ply() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, glb) = (dir.path().join("b.ply"), dir.path().join("b.glb"));
    for out in [&ply, &glb] {
        let st = gtex()
            .arg("bake")
            .arg("--texture")
            .arg(splat_file("lawn_patch_tiny_5cm.ply"))
            .arg("--mesh")
            .arg(data().join("meshes/tube.obj"))
            .arg("-o")
            .arg(out)
            .args(["--texel-size", "0.05", "-q"])
            .status()
            .unwrap();
        assert!(st.success());
    }
    // The same splats (the GLB's base mesh left out: the PLY has none).
    let s = compare_renders(&ply, &glb, &["--width", "96", "--camera", "orbit:20,30", "--no-mesh"], dir.path());
    assert_eq!(s["psnr"].as_f64(), Some(100.0), "{s}");
    // The base mesh carries normals and UVs.
    let (doc, _) = gtex::formats::gltf::container::parse(&std::fs::read(&glb).unwrap()).unwrap();
    let attrs = &doc["meshes"][1]["primitives"][0]["attributes"];
    assert!(attrs["NORMAL"].is_u64() && attrs["TEXCOORD_0"].is_u64(), "{attrs}");
}
