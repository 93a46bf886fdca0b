//! The CPU reference renderer against closed forms, on hard splats, and on every real capture.

mod common;
use common::*;
use common::{identity_camera as cam, splats};
use glam::{DVec3, Vec3};
use gtex::render::{self, camera, RenderOptions};

fn exact() -> RenderOptions {
    RenderOptions { dilation: 0.0, background: [0.0; 3], near: 0.01, ..Default::default() }
}

#[test]
fn one_isotropic_gaussian_matches_the_analytic_image() {
    let (w, h, f, z, sigma, o) = (64u32, 48u32, 100.0, 2.0f32, 0.08f64, 0.9f64);
    let s = splats(&[(Vec3::new(0.0, 0.0, z), sigma, o, [1.0, 0.5, 0.25])]);
    let img = render::render(&s, &cam(w, h, f), &exact());
    let sp = f * sigma / z as f64; // σ in pixels
    let mut worst = 0.0f64;
    for y in 0..h as usize {
        for x in 0..w as usize {
            let (dx, dy) = (x as f64 + 0.5 - w as f64 / 2.0, y as f64 + 0.5 - h as f64 / 2.0);
            let mut a = (o * (-0.5 * (dx * dx + dy * dy) / (sp * sp)).exp()).min(0.99);
            if a < 1.0 / 255.0 {
                a = 0.0;
            }
            let px = img.rgb[y * w as usize + x];
            for (c, want) in [1.0, 0.5, 0.25].iter().enumerate() {
                worst = worst.max((px[c] as f64 - want * a).abs());
            }
            assert!((img.alpha[y * w as usize + x] as f64 - a).abs() < 1e-5);
        }
    }
    assert!(worst < 1e-5, "max deviation from the analytic image {worst}");
    // Depth is the splat's depth wherever it is seen.
    let centre = (h as usize / 2) * w as usize + w as usize / 2;
    assert!((img.depth[centre] - z).abs() < 1e-5);
}

#[test]
fn dilation_widens_the_footprint_as_specified() {
    let s = splats(&[(Vec3::new(0.0, 0.0, 2.0), 0.01, 0.8, [1.0; 3])]);
    let c = cam(32, 32, 100.0);
    let img = render::render(&s, &c, &RenderOptions { dilation: 0.3, ..exact() });
    let sp2 = (100.0 * 0.01 / 2.0f64).powi(2) + 0.3;
    let (dx, dy) = (1.5, 0.5);
    let want = 0.8 * (-0.5 * (dx * dx + dy * dy) / sp2).exp();
    assert!((img.alpha[16 * 32 + 17] as f64 - want).abs() < 1e-5, "{} vs {want}", img.alpha[16 * 32 + 17]);
}

#[test]
fn two_gaussians_composite_front_to_back_whatever_their_order() {
    let front = (Vec3::new(0.0, 0.0, 2.0), 0.2, 0.8, [1.0, 0.0, 0.0]);
    let back = (Vec3::new(0.0, 0.0, 4.0), 0.4, 0.8, [0.0, 1.0, 0.0]);
    let c = cam(32, 32, 50.0);
    let opt = RenderOptions { background: [0.0, 0.0, 1.0], ..exact() };
    let a = render::render(&splats(&[front, back]), &c, &opt);
    let b = render::render(&splats(&[back, front]), &c, &opt);
    assert_eq!(a, b, "input order must not matter");
    // At the centre both alphas are ~0.8 (pixel centre half a pixel off the mean).
    let i = 16 * 32 + 16;
    let af = 0.8 * (-0.5 * 0.5 / (50.0 * 0.2 / 2.0f64).powi(2)).exp();
    let ab = 0.8 * (-0.5 * 0.5 / (50.0 * 0.4 / 4.0f64).powi(2)).exp();
    let px = a.rgb[i];
    assert!((px[0] as f64 - af).abs() < 1e-5);
    assert!((px[1] as f64 - (1.0 - af) * ab).abs() < 1e-5);
    assert!((px[2] as f64 - (1.0 - af) * (1.0 - ab)).abs() < 1e-5, "background through the remaining transmittance");
}

#[test]
fn early_termination_stops_before_transmittance_falls_below_1e4() {
    // Five nearly opaque splats in a row (α ≈ 0.98): after two, T ≈ 4e-4; the third would bring
    // it below 1e-4, so the pixel keeps exactly two and stops.
    let items: Vec<_> = (0..5).map(|k| (Vec3::new(0.0, 0.0, 1.0 + k as f32), 1.0, 0.98, [1.0, 1.0, 1.0])).collect();
    let img = render::render(&splats(&items), &cam(8, 8, 10.0), &exact());
    let alpha = |z: f64| 0.98 * (-0.5 * 0.5 / (10.0 / z).powi(2)).exp();
    let t2 = (1.0 - alpha(1.0)) * (1.0 - alpha(2.0));
    assert!(t2 * (1.0 - alpha(3.0)) < 1e-4 && t2 > 1e-4);
    let a = img.alpha[4 * 8 + 4] as f64;
    assert!((a - (1.0 - t2)).abs() < 1e-6, "{a} vs {}", 1.0 - t2);
}

#[test]
fn hard_splats_are_safe() {
    let c = cam(64, 64, 80.0);
    let mut s = splats(&[
        (Vec3::new(0.0, 0.0, 2.0), 1e-12, 1.0, [1.0; 3]), // near-zero scale, no dilation
        (Vec3::new(0.1, 0.0, 2.0), 1e6, 0.5, [1.0; 3]),   // huge
        (Vec3::new(0.0, 0.0, -1.0), 0.1, 1.0, [1.0; 3]),  // behind the camera
        (Vec3::new(0.0, 0.0, 0.0), 0.1, 1.0, [1.0; 3]),   // on the camera plane
        (Vec3::new(1e4, 0.0, 1e-3), 0.1, 1.0, [1.0; 3]),  // grazing, far off-axis
        (Vec3::new(0.0, 0.2, 3.0), 0.05, 1.0, [1.0; 3]),  // ordinary
    ]);
    // A needle: nearly singular covariance.
    s.scales[5] = glam::DVec3::new(0.05, 1e-9, 1e-9);
    for dilation in [0.0, 0.3] {
        let img = render::render(&s, &c, &RenderOptions { dilation, ..exact() });
        assert!(img.rgb.iter().flatten().chain(&img.alpha).chain(&img.depth).all(|v| v.is_finite()), "NaN in output");
        assert!(img.alpha.iter().all(|a| (0.0..=1.0).contains(a)));
    }
}

#[test]
fn output_does_not_depend_on_the_thread_count() {
    let (s, _) = gtex::formats::read_splats(&splat_file("lawn_patch_tiny_5cm.ply")).unwrap();
    let fr = gtex::frame::fit(&s, gtex::frame::Up::Auto);
    let c = camera::orbit(&fr, &camera::local_bounds(&fr, &s.positions), 30.0, 45.0, None, 160, 120);
    let run = |threads| {
        rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| render::render(&s, &c, &RenderOptions::default()))
    };
    let (a, b) = (run(1), run(3));
    assert!(a == b, "1 thread and 3 threads differ");
}

#[test]
fn every_capture_renders_not_blank_and_nan_free() {
    for &(name, _, _) in CAPTURES {
        let (s, _) = gtex::formats::read_splats(&splat_file(name)).unwrap();
        let fr = gtex::frame::fit(&s, gtex::frame::Up::Auto);
        let b = camera::local_bounds(&fr, &s.positions);
        for c in [camera::top(&fr, &b, 128, 128), camera::orbit(&fr, &b, 60.0, 30.0, None, 128, 96)] {
            let img = render::render(&s, &c, &RenderOptions::default());
            assert!(img.rgb.iter().flatten().all(|v| v.is_finite()), "{name}: NaN");
            let covered = img.alpha.iter().filter(|&&a| a > 0.5).count();
            // Objects (guitar, biker) fill less of a square frame than patches do.
            assert!(covered > img.alpha.len() / 50, "{name}: only {covered} covered pixels");
            let mean: f32 = img.rgb.iter().flatten().sum::<f32>() / (3 * img.rgb.len()) as f32;
            assert!(mean > 0.02, "{name}: blank image (mean {mean})");
        }
    }
}

#[test]
fn top_camera_frames_the_patch() {
    // A unit square of splats at z = 0 seen from the top fills the image (margin 5 %).
    let mut items = Vec::new();
    for i in 0..21 {
        for j in 0..21 {
            items.push((Vec3::new(i as f32 / 20.0, j as f32 / 20.0, 0.0), 0.02, 1.0, [1.0; 3]));
        }
    }
    let s = splats(&items);
    let fr = gtex::frame::fit(&s, gtex::frame::Up::Axis(Vec3::Z));
    let c = camera::top(&fr, &camera::local_bounds(&fr, &s.positions), 100, 100);
    let p = c.world_to_camera.transform_point3(DVec3::new(1.0, 1.0, 0.0));
    let (u, v) = (c.fx * p.x / p.z + c.cx, c.fy * p.y / p.z + c.cy);
    assert!((u - 97.6).abs() < 1.0 && (v - 2.4).abs() < 1.0, "corner (1,1) lands at ({u}, {v})");
}

#[test]
fn three_js_rules_match_their_closed_form() {
    // One isotropic Gaussian through three.js r187's rules (`--match three`): opacity and base colour
    // as bytes, α = o·√(det Σ / det(Σ + 0.3))·exp(−½ r²) with Σ dilated by 0.3 px², nothing beyond
    // 2 σ, no 0.99 cap, colour clamped to [0, 1].
    let (w, h, f, z, sigma, o) = (64u32, 48u32, 100.0, 2.0f32, 0.2f64, 1.0f64);
    let rgb = [1.4f32, 0.5, 0.25];
    let s = splats(&[(Vec3::new(0.0, 0.0, z), sigma, o, rgb)]);
    let three = RenderOptions { client: render::Client::Three, ..Default::default() };
    let img = render::render(&s, &cam(w, h, f), &three);
    let sp2 = (f * sigma / z as f64).powi(2); // σ² in pixels
    let var = sp2 + 0.3;
    let ob = (o * 255.0).round() / 255.0;
    let peak = ob * (sp2 * sp2 / (var * var)).sqrt();
    let want_rgb = [1.0, (0.5f64 * 255.0).round_ties_even() / 255.0, (0.25f64 * 255.0).round() / 255.0];
    let mut worst = 0.0f64;
    let (mut inside, mut cut) = (0, 0);
    for y in 0..h as usize {
        for x in 0..w as usize {
            let (dx, dy) = (x as f64 + 0.5 - w as f64 / 2.0, y as f64 + 0.5 - h as f64 / 2.0);
            let r2 = (dx * dx + dy * dy) / var;
            let a = if r2 > 4.0 { 0.0 } else { peak * (-0.5 * r2).exp() };
            if r2 > 4.0 && r2 < 9.0 {
                cut += 1;
            } else if r2 <= 4.0 {
                inside += 1;
            }
            let px = img.rgb[y * w as usize + x];
            for c in 0..3 {
                worst = worst.max((px[c] as f64 - want_rgb[c] * a).abs());
            }
        }
    }
    assert!(inside > 50 && cut > 50, "{inside} {cut}");
    assert!(worst < 2e-5, "max deviation from three.js's closed form {worst}");
    // The centre pixel: above the reference's 0.99 cap, and the red channel clamped to 1.
    let centre = (h as usize / 2) * w as usize + w as usize / 2;
    assert!(img.alpha[centre] > 0.99 * peak as f32 && peak > 0.99, "{peak}");
    let unclamped = render::render(&s, &cam(w, h, f), &RenderOptions { client: render::Client::ThreeUnclamped, ..Default::default() });
    assert!((unclamped.rgb[centre][0] / img.rgb[centre][0] - 1.4).abs() < 0.01, "{:?} {:?}", unclamped.rgb[centre], img.rgb[centre]);
    // The GPU renderer follows the reference only: asked to match, it refuses (and auto renders on the CPU).
    assert!(render::render_with(render::GpuMode::On, &s, &cam(w, h, f), &three).is_err());
    let (auto, name) = render::render_with(render::GpuMode::Auto, &s, &cam(w, h, f), &three).unwrap();
    assert_eq!((auto.rgb, name.as_str()), (img.rgb, "cpu"));
}
