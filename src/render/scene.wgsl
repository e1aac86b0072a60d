// Scene pass: shaded colour, metric depth along the optical axis and the
// object id per pixel; and a depth-only pass from the light for shadows.

struct Frame {
    clip_from_world: mat4x4<f32>,
    light_clip_from_world: mat4x4<f32>,
    // Camera position (xyz) and unused w.
    camera_pos: vec4<f32>,
    // Optical axis of the camera in the world (xyz).
    camera_forward: vec4<f32>,
    // Direction the light travels (xyz), intensity (w).
    light_dir: vec4<f32>,
    // Ambient (x), shadow bias (y), how far along its normal a point moves before its
    // shadow lookup (z; metres).
    params: vec4<f32>,
};

// No branch or loop may depend on `frame` alone: see the bind group layout in gpu.rs.
@group(0) @binding(0) var<uniform> frame: Frame;
@group(1) @binding(0) var shadow_map: texture_depth_2d;
@group(1) @binding(1) var shadow_sampler: sampler_comparison;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec3<f32>,
    // Object id, material, texture seed.
    @location(3) tag: vec3<u32>,
};

// The fragment stage reads no uniform: lavapipe reads each uniform value, at each
// use, as eight loads (one a lane) checked against the buffer's size, and the light's
// matrix alone is sixteen. What it needs of `frame` comes from the vertex stage:
// affine functions of the position (the light-space point, the view vector, the
// depth), interpolated as the position is, so equal to what the fragment would work
// out from it to rounding; and the constants as flat inputs, read once a triangle.
struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec3<f32>,
    @location(3) @interpolate(flat) tag: vec3<u32>,
    // The light's clip coordinates of the point, and of its normal (w 0).
    @location(4) light: vec4<f32>,
    @location(5) light_normal: vec3<f32>,
    // From the point to the camera.
    @location(6) view: vec3<f32>,
    // Along the optical axis.
    @location(7) depth_m: f32,
    // Towards the light (xyz), intensity (w).
    @location(8) @interpolate(flat) to_light: vec4<f32>,
    @location(9) @interpolate(flat) params: vec4<f32>,
};

@vertex
fn vs_shadow(v: VertexIn) -> @builtin(position) vec4<f32> {
    return frame.light_clip_from_world * vec4<f32>(v.position, 1.0);
}

// One triangle over the whole target at the far plane (depth 1): the shadow map's
// window is cleared by drawing it there, inside the window's scissor.
@vertex
fn vs_far(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    let x = f32((i << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(i & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 1.0, 1.0);
}

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    var o: VertexOut;
    o.clip = frame.clip_from_world * vec4<f32>(v.position, 1.0);
    o.world = v.position;
    o.normal = v.normal;
    o.color = v.color;
    o.tag = v.tag;
    o.light = frame.light_clip_from_world * vec4<f32>(v.position, 1.0);
    o.light_normal = (frame.light_clip_from_world * vec4<f32>(v.normal, 0.0)).xyz;
    o.view = frame.camera_pos.xyz - v.position;
    o.depth_m = dot(v.position - frame.camera_pos.xyz, frame.camera_forward.xyz);
    o.to_light = vec4<f32>(-normalize(frame.light_dir.xyz), frame.light_dir.w);
    o.params = frame.params;
    return o;
}

struct FragmentOut {
    @location(0) color: vec4<f32>,
    @location(1) depth_m: f32,
    @location(2) id: u32,
};

fn hash3(p: vec3<f32>) -> f32 {
    let q = fract(p * 0.1031);
    let r = q + dot(q, q.yzx + 33.33);
    return fract((r.x + r.y) * r.z);
}

// Value noise, for per-object surface texture.
fn noise3(p: vec3<f32>) -> f32 {
    let i = floor(p);
    let f = fract(p);
    let u = f * f * (3.0 - 2.0 * f);
    let a = mix(mix(hash3(i), hash3(i + vec3(1.0, 0.0, 0.0)), u.x),
                mix(hash3(i + vec3(0.0, 1.0, 0.0)), hash3(i + vec3(1.0, 1.0, 0.0)), u.x), u.y);
    let b = mix(mix(hash3(i + vec3(0.0, 0.0, 1.0)), hash3(i + vec3(1.0, 0.0, 1.0)), u.x),
                mix(hash3(i + vec3(0.0, 1.0, 1.0)), hash3(i + vec3(1.0, 1.0, 1.0)), u.x), u.y);
    return mix(a, b, u.z);
}

fn shadow_factor(v: VertexOut) -> f32 {
    // The point moved along its unit normal by params.z, in the light's clip space
    // (where the move is the normal's image, scaled).
    let offset = v.params.z / length(v.normal);
    let lc = v.light + vec4<f32>(v.light_normal * offset, 0.0);
    let ndc = lc.xyz / lc.w;
    let uv = vec2<f32>(ndc.x * 0.5 + 0.5, 0.5 - ndc.y * 0.5);
    if (uv.x < 0.0 || uv.x > 1.0 || uv.y < 0.0 || uv.y > 1.0 || ndc.z > 1.0) {
        return 1.0;
    }
    // Nine bilinear comparison taps a texel apart (a 3x3 PCF) weigh the 4x4 texels
    // around the point by (1 - f, 1, 1, f) along each axis, f the point's fraction
    // between texels. Two bilinear taps an axis give the same weights: one between the
    // first two texels, weighing 2 - f, one between the last two, weighing 1 + f. Four
    // taps instead of nine, the same shadows to rounding.
    let size = vec2<f32>(textureDimensions(shadow_map));
    let s = uv * size - 0.5;
    let i = floor(s);
    let f = s - i;
    let w0 = 2.0 - f;
    let w1 = 1.0 + f;
    let p0 = (i - 1.0 + 1.0 / w0 + 0.5) / size;
    let p1 = (i + 1.0 + f / w1 + 0.5) / size;
    let z = ndc.z - v.params.y;
    let lit = w0.x * w0.y * textureSampleCompareLevel(shadow_map, shadow_sampler, p0, z)
        + w1.x * w0.y * textureSampleCompareLevel(shadow_map, shadow_sampler, vec2(p1.x, p0.y), z)
        + w0.x * w1.y * textureSampleCompareLevel(shadow_map, shadow_sampler, vec2(p0.x, p1.y), z)
        + w1.x * w1.y * textureSampleCompareLevel(shadow_map, shadow_sampler, p1, z);
    return lit / 9.0;
}

@fragment
fn fs_main(v: VertexOut) -> FragmentOut {
    // Front faces alone reach here (the camera's passes cull back faces).
    let n = normalize(v.normal);
    let l = v.to_light.xyz;
    let diffuse = max(dot(n, l), 0.0) * v.to_light.w * shadow_factor(v);
    // Procedural texture: two octaves of value noise keyed by the seed.
    let seed = f32(v.tag.z % 997u);
    let t = 0.75 * noise3(v.world * 60.0 + seed) + 0.25 * noise3(v.world * 240.0 + seed * 1.7);
    let albedo = v.color * (0.8 + 0.4 * t);
    var rgb = albedo * (v.params.x + diffuse);
    // Glossy materials (1) get a specular highlight.
    if (v.tag.y == 1u) {
        let view = normalize(v.view);
        let h = normalize(l + view);
        rgb += vec3<f32>(0.5) * pow(max(dot(n, h), 0.0), 40.0) * v.to_light.w;
    }
    var o: FragmentOut;
    // Stored sRGB-encoded, as a camera delivers it.
    o.color = vec4<f32>(pow(clamp(rgb, vec3<f32>(0.0), vec3<f32>(1.0)), vec3<f32>(1.0 / 2.2)), 1.0);
    o.depth_m = v.depth_m;
    o.id = v.tag.x;
    return o;
}
