// The viewer's presentation pass: a full-screen triangle that shows the rasterizer's output
// buffer (already composited over the background) on the window's surface, with a line of
// text (splat count, frame time) drawn from a built-in 3×5 pixel font in the top-left corner.

struct Blit {
    width: u32,
    height: u32,
    // 1 when the surface is sRGB, so stored (display-referred) values are decoded first.
    srgb_surface: u32,
    // Characters in `text` (glyph codes, see GLYPHS), four per vec4.
    text_len: u32,
    text: array<vec4<u32>, 8>,
}

@group(0) @binding(0) var<uniform> blit: Blit;
@group(0) @binding(1) var<storage, read> color: array<vec4<f32>>;

// 3×5 glyphs, row-major from the top, 3 bits per row (most significant = left column).
// Codes: 0–9 digits, 10 '.', 11 ' ', 12 S, 13 P, 14 L, 15 A, 16 T, 17 M, 18 F, 19 /.
const GLYPHS = array<u32, 20>(
    0x7b6fu, 0x2c97u, 0x73e7u, 0x72cfu, 0x5bc9u, 0x79cfu, 0x79efu, 0x7249u, 0x7befu, 0x7bcfu,
    0x0002u, 0x0000u, 0x388eu, 0x6ba4u, 0x4927u, 0x2bedu, 0x7492u, 0x5fedu, 0x79a4u, 0x12a4u,
);
// Pixels per font pixel, and the margin around the text.
const SCALE: u32 = 3u;
const MARGIN: u32 = 6u;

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

// 1 where the text is lit, 0 on its backing box, -1 outside the box.
fn text_at(x: u32, y: u32) -> i32 {
    let cell = 4u * SCALE;
    let w = blit.text_len * cell + 2u * MARGIN;
    let h = 5u * SCALE + 2u * MARGIN;
    if x >= w || y >= h {
        return -1;
    }
    if x < MARGIN || y < MARGIN || x >= w - MARGIN || y >= h - MARGIN {
        return 0;
    }
    let i = (x - MARGIN) / cell;
    let col = ((x - MARGIN) % cell) / SCALE;
    let row = (y - MARGIN) / SCALE;
    if col >= 3u {
        return 0;
    }
    let code = blit.text[i / 4u][i % 4u];
    let bits = GLYPHS[min(code, 19u)];
    return i32((bits >> ((4u - row) * 3u + (2u - col))) & 1u);
}

@fragment
fn fs(@builtin(position) p: vec4<f32>) -> @location(0) vec4<f32> {
    let x = min(u32(p.x), blit.width - 1u);
    let y = min(u32(p.y), blit.height - 1u);
    var c = clamp(color[y * blit.width + x].xyz, vec3<f32>(0.0), vec3<f32>(1.0));
    let t = text_at(x, y);
    if t == 1 {
        c = vec3<f32>(1.0);
    } else if t == 0 {
        c = c * 0.35;
    }
    if blit.srgb_surface == 1u {
        c = to_linear(c);
    }
    return vec4<f32>(c, 1.0);
}
