// The viewer's presentation pass: a full-screen triangle that shows the rasterizer's output
// buffer (already composited over the background) on the window's surface.

struct Blit {
    width: u32,
    height: u32,
    // 1 when the surface is sRGB and stored values must be decoded first (the renderer's
    // colours are display-referred), 0 otherwise.
    srgb_surface: u32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> blit: Blit;
@group(0) @binding(1) var<storage, read> color: array<vec4<f32>>;

@vertex
fn vs(@builtin(vertex_index) v: u32) -> @builtin(position) vec4<f32> {
    let uv = vec2<f32>(f32((v << 1u) & 2u), f32(v & 2u));
    return vec4<f32>(uv * 2.0 - 1.0, 0.0, 1.0);
}

fn to_linear(c: vec3<f32>) -> vec3<f32> {
    let lo = c / 12.92;
    let hi = pow((c + 0.055) / 1.055, vec3<f32>(2.4));
    return select(hi, lo, c <= vec3<f32>(0.04045));
}

@fragment
fn fs(@builtin(position) p: vec4<f32>) -> @location(0) vec4<f32> {
    let x = min(u32(p.x), blit.width - 1u);
    let y = min(u32(p.y), blit.height - 1u);
    var c = clamp(color[y * blit.width + x].xyz, vec3<f32>(0.0), vec3<f32>(1.0));
    if blit.srgb_surface == 1u {
        c = to_linear(c);
    }
    return vec4<f32>(c, 1.0);
}
