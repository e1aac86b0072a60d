// Near-eye IR image of the modelled eye, ray traced per pixel: eyelids and
// lashes on a shell fixed to the head, the cornea (with the LEDs' glints as
// specular reflections), refraction into the anterior chamber, the iris and
// the dark pupil, and the sclera. Lengths in millimetres, head frame.

struct EyeUniform {
    cam_x: vec4<f32>,      // head_from_camera rotation columns
    cam_y: vec4<f32>,
    cam_z: vec4<f32>,
    cam_pos: vec4<f32>,
    intr: vec4<f32>,       // fx, fy, cx, cy
    dims: vec4<u32>,       // width, height, samples per axis (= SAMPLES), noise seed
    eye: vec4<f32>,        // rotation centre, eyeball radius
    cornea: vec4<f32>,     // centre, radius
    pupil: vec4<f32>,      // centre, radius
    axis: vec4<f32>,       // optical axis, iris radius
    lid: vec4<f32>,        // shell radius, upper deg, lower deg, openness
    optics: vec4<f32>,     // refractive index, exposure, noise sigma, blur spread
    misc: vec4<f32>,       // led count, glint gain, led radius, iris seed
    lidf: vec4<f32>,       // upper follow, lower follow, gaze elevation deg
    iris_u: vec4<f32>,     // two unit vectors across the optical axis, for the
    iris_v: vec4<f32>,     // iris fibres' angle
    // The LEDs: position, and 1 (0 for a camera with fewer than four).
    led0: vec4<f32>,
    led1: vec4<f32>,
    led2: vec4<f32>,
    led3: vec4<f32>,
};

// A uniform buffer: lavapipe (Mesa 22.3) reads a storage buffer lane by lane, which
// made this shader more than three times slower. Lavapipe also compiles a variant of
// a shader for each new value of a uniform that decides a branch or a loop's end by
// itself (keeping each, about 2 MB), so no branch or loop here may depend on `u`
// alone: the sample loops' count is the pipeline constant below, fixed per pipeline.
@group(0) @binding(0) var<uniform> u: EyeUniform;

// Lavapipe reads a uniform at every use as eight loads, one a lane, each checked
// against the buffer's size: about a quarter of this pass, even with the uniform
// copied to a private variable first (the compiler forwards the copy's reads to the
// uniform). So the vertex shader reads it, for the three vertices of the pass, and
// hands it to the fragment shader as flat inputs, which lavapipe reads once a triangle.
// Nineteen of them: `Renderer::new` asks the device for as many (lavapipe allows 31;
// WebGPU's default is 16). The uniform's fields less `dims`, whose noise seed comes as
// the two offsets the noise needs.
struct Params {
    @builtin(position) frag: vec4<f32>,
    @location(0) @interpolate(flat) cam_x: vec4<f32>,   // w: the noise seed's x offset
    @location(1) @interpolate(flat) cam_y: vec4<f32>,   // w: its y offset
    @location(2) @interpolate(flat) cam_z: vec4<f32>,
    @location(3) @interpolate(flat) cam_pos: vec4<f32>,
    @location(4) @interpolate(flat) intr: vec4<f32>,
    @location(5) @interpolate(flat) eye: vec4<f32>,
    @location(6) @interpolate(flat) cornea: vec4<f32>,
    @location(7) @interpolate(flat) pupil: vec4<f32>,
    @location(8) @interpolate(flat) axis: vec4<f32>,
    @location(9) @interpolate(flat) lid: vec4<f32>,
    @location(10) @interpolate(flat) optics: vec4<f32>,
    @location(11) @interpolate(flat) misc: vec4<f32>,
    @location(12) @interpolate(flat) lidf: vec4<f32>,
    @location(13) @interpolate(flat) iris_u: vec4<f32>,
    @location(14) @interpolate(flat) iris_v: vec4<f32>,
    @location(15) @interpolate(flat) led0: vec4<f32>,
    @location(16) @interpolate(flat) led1: vec4<f32>,
    @location(17) @interpolate(flat) led2: vec4<f32>,
    @location(18) @interpolate(flat) led3: vec4<f32>,
};

// The fragment's inputs, for the functions below. (Lavapipe runs a branch for a group
// of eight pixels when any of them takes it, under lane masks, so `shade` computes each
// surface's terms and selects between them: the same work, with no masked stores.)
var<private> U: Params;

// Samples along each axis of a pixel that an edge crosses (see `fs_eye`), and whether
// only those pixels take them (false: every pixel, for a reference render).
override SAMPLES: u32 = 2u;
override ADAPTIVE: bool = true;

// The iris fibres a radian about the optical axis.
const FIBRES: f32 = 40.0;

const SKIN: u32 = 1u;
const LASH: u32 = 2u;
const SCLERA: u32 = 3u;
const IRIS: u32 = 4u;
const PUPIL: u32 = 5u;

fn hash2(p: vec2<f32>) -> f32 {
    let q = fract(vec3<f32>(p.xyx) * 0.1031);
    let r = q + dot(q, q.yzx + 33.33);
    return fract((r.x + r.y) * r.z);
}

// Value noise: the hashes of the four whole-number corners around p, blended smoothly,
// so a texture has no edges to alias.
fn noise2(p: vec2<f32>) -> f32 {
    let i = floor(p);
    let f = p - i;
    let w = f * f * (3.0 - 2.0 * f);
    let a = mix(hash2(i), hash2(i + vec2<f32>(1.0, 0.0)), w.x);
    let b = mix(hash2(i + vec2<f32>(0.0, 1.0)), hash2(i + vec2<f32>(1.0, 1.0)), w.x);
    return mix(a, b, w.y);
}

// The iris fibres' texture at fibre coordinate `at`: one value a fibre, blended
// smoothly between fibres.
fn fibre(at: f32) -> f32 {
    let fi = floor(at);
    let ff = at - fi;
    return mix(hash2(vec2<f32>(fi, U.misc.w)), hash2(vec2<f32>(fi + 1.0, U.misc.w)), ff * ff * (3.0 - 2.0 * ff));
}

// Distance along the unit ray to the sphere's near side, -1 where the ray misses it.
fn ray_sphere(o: vec3<f32>, d: vec3<f32>, c: vec3<f32>, r: f32) -> f32 {
    let b = dot(o - c, d);
    let dd = disc(o, d, c, r);
    return select(-b - sqrt(max(dd, 0.0)), -1.0, dd < 0.0);
}

// The unit ray's discriminant against the sphere: negative where it misses, 0 on the
// sphere's outline.
fn disc(o: vec3<f32>, d: vec3<f32>, c: vec3<f32>, r: f32) -> f32 {
    let oc = o - c;
    let b = dot(oc, d);
    return b * b - (dot(oc, oc) - r * r);
}

// Where a point of the lid shell lies against the lids' margins and the lashes.
struct Lid {
    // In the fissure between the lids, and covered by a lash.
    inside: bool,
    lash: bool,
    // Elevation above the upper and the lower margin (degrees): 0 on the margin.
    upper: f32,
    lower: f32,
    // The lash strand's coordinate (strands change at whole numbers), and how far the
    // point is from its strand's tip (0 there; it jumps from strand to strand, and
    // changes within one as `below`, the elevation under the upper margin, does).
    strand_at: f32,
    tip: f32,
    below: f32,
};

fn lid_at(p: vec3<f32>) -> Lid {
    let v = p - U.eye.xyz;
    let az = degrees(atan2(v.y, v.x));
    let el = degrees(asin(clamp(v.z / length(v), -1.0, 1.0)));
    let s = (az / 45.0) * (az / 45.0);
    let up = U.lid.y * (1.0 - s) + U.lidf.x * U.lidf.z;
    let lo = U.lid.z * (1.0 - s) + U.lidf.y * U.lidf.z;
    let mid = 0.5 * (up + lo) - 4.0;
    let o = clamp(U.lid.w, 0.0, 1.0);
    let upper = mid + (up - mid) * o;
    let lower = mid + (lo - mid) * o;
    var l: Lid;
    l.inside = el < upper && el > lower;
    // Lashes hang from the upper margin into the fissure.
    let below = upper - el;
    l.strand_at = az * 2.5;
    let strand = hash2(vec2<f32>(floor(l.strand_at), 7.0));
    l.lash = l.inside && below > 0.0 && below < 2.2 && strand > 0.55 && below < 2.2 * strand;
    l.upper = el - upper;
    l.lower = el - lower;
    l.tip = below - 2.2 * select(strand, 1.0, strand <= 0.55);
    l.below = below;
    return l;
}

// Irradiance at x (normal n) from one LED of weight w.
fn led_irradiance(led: vec4<f32>, x: vec3<f32>, n: vec3<f32>) -> f32 {
    let l = led.xyz - x;
    let inv = inverseSqrt(dot(l, l));
    return led.w * max(dot(n, l) * inv, 0.0) * 250.0 * inv * inv;
}

fn irradiance(x: vec3<f32>, n: vec3<f32>) -> f32 {
    return led_irradiance(U.led0, x, n) + led_irradiance(U.led1, x, n)
        + led_irradiance(U.led2, x, n) + led_irradiance(U.led3, x, n);
}

// One LED's glint: the ray reflected at s (direction r) passing near the LED.
fn led_glint(led: vec4<f32>, s: vec3<f32>, r: vec3<f32>) -> f32 {
    let to_l = led.xyz - s;
    let along = dot(to_l, r);
    let miss2 = max(dot(to_l, to_l) - along * along, 0.0);
    let sigma = U.misc.z;
    return select(0.0, led.w * exp(-miss2 / (sigma * sigma)), along > 0.0);
}

struct Hit {
    value: f32,
    label: u32,
    glint: f32,
    // What decides whether a pixel needs more than its centre sample: quantities that
    // are 0 on an edge between surfaces or texture cells (see `fs_eye`).
    lid_disc: f32,      // the lid shell's outline (ray-sphere discriminant)
    cornea_disc: f32,   // the cornea sphere's outline
    cap: f32,           // the cornea cap's border on the eyeball
    bulge: f32,         // where the cornea passes in front of the lids
    lid: Lid,
    sclera_disc: f32,   // the eyeball's outline
    pupil_edge: f32,    // the pupil's and the iris' rims, in the iris plane
    iris_edge: f32,
    fibre_at: f32,      // the iris fibres' coordinate: one fibre per unit
    // The fibre texture's value here, and the value's change with it (0 off the iris).
    fibre: f32,
    fibre_gain: f32,
    glint_term: f32,
    on_cornea: bool,
    in_fissure: bool,
    lid_hit: bool,
    cornea_hit: bool,
};

fn shade(o: vec3<f32>, d: vec3<f32>) -> Hit {
    var h: Hit;
    let ambient = 0.04;
    let axis = U.axis.xyz;
    // The lids are a shell hugging the eyeball; the cornea bulges through
    // the fissure between them. Whichever is met first decides.
    let t_lid = ray_sphere(o, d, U.eye.xyz, U.lid.x);
    let tc0 = ray_sphere(o, d, U.cornea.xyz, U.cornea.w);
    let s = o + d * tc0;
    let from_eye = s - U.eye.xyz;
    let on_cap = tc0 > 0.0 && dot(from_eye, from_eye) >= U.eye.w * U.eye.w;
    let bulge_first = on_cap && (t_lid < 0.0 || tc0 < t_lid);
    let background = !bulge_first && t_lid <= 0.0;
    let lp = select(o + d * t_lid, s, bulge_first);
    let lid = lid_at(lp);
    let is_lash = lid.lash;
    let is_lid = !is_lash && !lid.inside;
    let is_cornea = !is_lash && !is_lid && on_cap;
    let is_sclera = !is_lash && !is_lid && !on_cap;
    // The cornea: the LEDs' glints, then the refracted ray to the iris plane.
    let nc = (s - U.cornea.xyz) / U.cornea.w;
    let r = reflect(d, nc);
    let g = led_glint(U.led0, s, r) + led_glint(U.led1, s, r) + led_glint(U.led2, s, r)
        + led_glint(U.led3, s, r);
    let rd = refract(d, nc, 1.0 / U.optics.x);
    let denom = dot(rd, axis);
    let crosses = abs(denom) > 1e-6;
    let tp = dot(U.pupil.xyz - s, axis) / select(1.0, denom, crosses);
    let rel = s + rd * tp - U.pupil.xyz;
    let rq = length(rel);
    let in_pupil = crosses && rq < U.pupil.w;
    let in_iris = crosses && !in_pupil && rq < U.axis.w;
    // Radial fibres and a darker collarette.
    let fibre_at = atan2(dot(rel, U.iris_v.xyz), dot(rel, U.iris_u.xyz)) * FIBRES;
    let fib = fibre(fibre_at);
    let ring = smoothstep(U.pupil.w, U.pupil.w + 0.8, rq);
    let iris = (0.26 + 0.14 * fib) * (0.75 + 0.25 * ring);
    let cornea_k = select(select(0.55, iris, in_iris), 0.03, in_pupil);
    let cornea_label = select(select(SCLERA, IRIS, in_iris), PUPIL, in_pupil);
    // The sclera seen through the fissure.
    let te = ray_sphere(o, d, U.eye.xyz, U.eye.w);
    let pe = o + d * te;
    let sclera = is_sclera && te > 0.0;
    let vein = noise2(pe.yz * 3.0);
    // The lid's skin.
    let tex = 0.9 + 0.2 * noise2(lp.yz * 4.0);
    // Each surface's point lit, normal and terms of k * irradiance + c + c2.
    // The iris and the pupil are lit where the refracted ray meets their plane, facing
    // out along the optical axis (not at the cornea above them, whose normal turns away
    // from the LEDs towards the cornea's rim and left the iris there almost as dark as
    // the pupil).
    let iris_plane = is_cornea && (in_iris || in_pupil);
    let p = select(select(select(lp, s, is_cornea), rel + U.pupil.xyz, iris_plane), pe, sclera);
    let n = select(select(select(normalize(lp - U.eye.xyz), nc, is_cornea), axis, iris_plane), (pe - U.eye.xyz) / U.eye.w, sclera);
    var k = select(0.0, 0.05, is_lash);
    k = select(k, 0.35 * tex, is_lid);
    k = select(k, cornea_k, is_cornea);
    k = select(k, 0.5 + 0.1 * vein, sclera);
    let c = select(ambient, 0.02, is_lash);
    let c2 = select(0.0, U.misc.y * g, is_cornea);
    var label = select(SKIN, LASH, is_lash);
    label = select(label, cornea_label, is_cornea);
    label = select(label, SCLERA, sclera);
    let irr = irradiance(p, n);
    h.value = select(k * irr + c + c2, 0.3 + ambient, background);
    h.fibre = fib;
    h.fibre_gain = select(0.0, 0.14 * (0.75 + 0.25 * ring) * irr, is_cornea && in_iris && !background);
    h.label = select(label, SKIN, background);
    h.glint = select(0.0, 1.0, is_cornea && !background && g > 0.5);
    h.lid_disc = disc(o, d, U.eye.xyz, U.lid.x);
    h.cornea_disc = disc(o, d, U.cornea.xyz, U.cornea.w);
    h.cap = dot(from_eye, from_eye) - U.eye.w * U.eye.w;
    h.bulge = t_lid - tc0;
    h.lid = lid;
    h.sclera_disc = disc(o, d, U.eye.xyz, U.eye.w);
    h.pupil_edge = rq - U.pupil.w;
    h.iris_edge = rq - U.axis.w;
    h.fibre_at = fibre_at;
    h.glint_term = select(0.0, g, is_cornea && !background);
    h.on_cornea = is_cornea && !background;
    h.in_fissure = lid.inside && !background;
    h.lid_hit = t_lid > 0.0;
    h.cornea_hit = tc0 > 0.0;
    return h;
}

// Whether an edge (where q is 0) passes within `reach` pixels of the pixel's centre,
// from q's change between neighbouring pixels. Where q jumps between them, a jump
// could hide its slope: such a q gives its slope from a smooth quantity instead.
fn near(q: f32, reach: f32) -> bool {
    return abs(q) < reach * fwidthFine(q);
}

fn near_sloped(q: f32, like: f32, reach: f32) -> bool {
    return abs(q) < reach * fwidthFine(like);
}

// Whether a cell border (a whole number of x) passes within `reach` pixels.
fn near_cell(x: f32, reach: f32) -> bool {
    return abs(x - round(x)) < reach * fwidthFine(x);
}

fn gauss(seed: vec2<f32>) -> f32 {
    let u1 = max(hash2(seed), 1e-6);
    let u2 = hash2(seed + vec2<f32>(17.3, 91.7));
    return sqrt(-2.0 * log(u1)) * cos(6.2831853 * u2);
}

@vertex
fn vs_full(@builtin(vertex_index) i: u32) -> Params {
    // One triangle covering the whole target.
    let x = f32((i << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(i & 2u) * 2.0 - 1.0;
    var o: Params;
    o.frag = vec4<f32>(x, y, 0.0, 1.0);
    o.cam_x = vec4<f32>(u.cam_x.xyz, f32(u.dims.w % 1000u) * 0.37);
    o.cam_y = vec4<f32>(u.cam_y.xyz, f32(u.dims.w / 1000u) * 0.61);
    o.cam_z = u.cam_z;
    o.cam_pos = u.cam_pos;
    o.intr = u.intr;
    o.eye = u.eye;
    o.cornea = u.cornea;
    o.pupil = u.pupil;
    o.axis = u.axis;
    o.lid = u.lid;
    o.optics = u.optics;
    o.misc = u.misc;
    o.lidf = u.lidf;
    o.iris_u = u.iris_u;
    o.iris_v = u.iris_v;
    o.led0 = u.led0;
    o.led1 = u.led1;
    o.led2 = u.led2;
    o.led3 = u.led3;
    return o;
}

// The first pass's output: the pixel from its centre sample, and whether it takes the
// n x n samples (depth 0; 1 where not), which the second pass's depth test reads.
struct FirstPass {
    @location(0) color: vec4<f32>,
    @builtin(frag_depth) more: f32,
};

// The grey level of a pixel whose samples summed `sum` over `k`, with sensor noise:
// read noise plus shot noise.
fn finish(sum: f32, k: f32, centre: vec2<f32>) -> f32 {
    var v = U.optics.y * sum / k;
    let seed = vec2<f32>(centre.x + U.cam_x.w, centre.y + U.cam_y.w);
    v += gauss(seed) * U.optics.z * (1.0 + 2.0 * sqrt(max(v, 0.0)));
    return clamp(v, 0.0, 1.0);
}

// Sample (i, j) of a pixel's n x n, in pixels from its centre: a grid `spread` pixels
// wide.
fn sample_offset(i: u32, j: u32, n: u32, spread: f32) -> vec2<f32> {
    return ((vec2<f32>(f32(i), f32(j)) + 0.5) / f32(n) - 0.5) * spread;
}

// The pixel's ray through `off` (in pixels) from its centre.
fn ray(centre: vec2<f32>, off: vec2<f32>) -> vec3<f32> {
    let dc = (centre + off - U.intr.zw) * (1.0 / U.intr.xy);
    return normalize(U.cam_x.xyz * dc.x + U.cam_y.xyz * dc.y + U.cam_z.xyz);
}

@fragment
fn fs_eye(params: Params) -> FirstPass {
    U = params;
    let centre = vec2<f32>(f32(u32(U.frag.x)), f32(u32(U.frag.y)));
    let n = SAMPLES;
    let spread = U.optics.w;
    // The pixel's centre sample first. With its neighbours' it tells whether an edge
    // between surfaces, lash strands or rims, or a glint, lies among the pixel's
    // samples (up to (1/2 - 1/2n) * spread pixels off centre; the test looks half as
    // far again): for each edge a quantity that is 0 on it, and whether the pixel is
    // nearer its 0 than its change from pixel to pixel allows (`near`). Only such
    // pixels take the n x n samples, in the second pass (`fs_samples`); where no edge
    // is near, those samples would all see one surface, and their mean differs from
    // the centre sample by the shading's curvature alone (tests/render.rs compares
    // the two).
    let h = shade(U.cam_pos.xyz, ray(centre, vec2<f32>(0.0)));
    let reach = 1.5 * (0.5 - 0.5 / f32(n)) * spread;
    // Derivatives must be taken where every pixel of a quad takes them: all first.
    let n_shell = near(h.lid_disc, reach);
    let n_cornea = near(h.cornea_disc, reach);
    let n_cap = near(h.cap, reach);
    let n_bulge = near(h.bulge, reach);
    let n_eyeball = near(h.sclera_disc, reach);
    let n_upper = near(h.lid.upper, reach);
    let n_lower = near(h.lid.lower, reach);
    let n_strand = near_cell(h.lid.strand_at, reach);
    let n_tip = near_sloped(h.lid.tip, h.lid.below, reach);
    let n_pupil = near(h.pupil_edge, reach);
    let n_iris = near(h.iris_edge, reach);
    // The fibres are smooth, but where four or more pass through a pixel's width the
    // centre sample no longer stands for the pixel.
    let fibre_dx = dpdxFine(h.fibre_at);
    let fibre_dy = dpdyFine(h.fibre_at);
    let fibre_w = abs(fibre_dx) + abs(fibre_dy);
    let fine_fibres = fibre_w > 0.25;
    // Each test counts where its edge can be seen: the cornea's outline and the cap's
    // border where nothing hides the cornea (in the fissure, off the lid shell, or
    // bulging before the lids); its passing in front of the lids on the cap; the
    // eyeball's outline in the fissure; each lid margin where the other lid leaves the
    // fissure open; the lashes' strands and tips in the band below the upper margin;
    // and the pupil's and iris' rims, fine fibres and the glints on the cornea. (The
    // skin, sclera and iris fibre textures are value noise, with no edges.)
    let cornea_front = h.in_fissure || !h.lid_hit || h.bulge > 0.0;
    let cornea = cornea_front && (n_cornea || (n_cap && h.cornea_hit));
    let bulge = n_bulge && h.cornea_hit && h.lid_hit && h.cap > -4.0;
    let eyeball = n_eyeball && h.in_fissure;
    let on_shell = h.lid_hit || h.cornea_hit;
    let margins = on_shell && ((n_upper && h.lid.lower > -1.0) || (n_lower && h.lid.upper < 1.0));
    let lash_band = h.lid.upper < 1.0 && h.lid.upper > -3.0 && h.lid.lower > -1.0 && on_shell;
    let lashes = lash_band && (n_strand || n_tip);
    // (A glint's tail counts from 0.003: at 0.01, tails over the iris that a sample
    // saw brighter were 0.03 off.)
    let rims = n_pupil || n_iris || h.glint_term > 0.003;
    let others = n_shell || cornea || bulge || eyeball || margins || lashes || (h.on_cornea && rims);
    let fibres = h.on_cornea && fine_fibres && h.label == IRIS;
    // Where the fine fibres alone call for the samples (half the pixels that would
    // take them), the samples would differ from the centre only in the fibre texture
    // and the shading's curvature: such a pixel takes, in place of its centre's
    // texture, the texture's mean at the samples' fibre coordinates, found from the
    // coordinate's change to the neighbouring pixels. Not within 6 degrees of the upper
    // lid's margin (the lash tests miss tips over the iris where the cornea bulges
    // before the lids; the fibres' test caught them), nor within three pixels of the
    // texture's seam, where the fibres' angle turns from pi to -pi and their texture
    // jumps.
    let to_seam = FIBRES * 3.14159265 - abs(h.fibre_at);
    let fibre_mean = fibres && !others && h.lid.upper < -6.0 && to_seam > 3.0 * fibre_w;
    var fibre_sum = 0.0;
    for (var j = 0u; j < n; j++) {
        for (var i = 0u; i < n; i++) {
            let off = sample_offset(i, j, n, spread);
            fibre_sum += fibre(h.fibre_at + fibre_dx * off.x + fibre_dy * off.y);
        }
    }
    let value = select(h.value, h.value + h.fibre_gain * (fibre_sum / f32(n * n) - h.fibre), fibre_mean);
    let edge = others || (fibres && !fibre_mean);
    // The samples are taken in a second pass over the pixels this one marks, not in a
    // branch here: lavapipe ran this pass 1.6 times as long with the samples in a
    // branch that no pixel took (a loop of cheap work there cost 6 %), and its depth
    // test skips the second pass's unmarked pixels before their shader runs.
    var out: FirstPass;
    let pupil = select(0.0, 1.0, h.label == PUPIL);
    out.color = vec4<f32>(finish(value, 1.0, centre), pupil, h.glint, f32(h.label) / 255.0);
    out.more = select(1.0, 0.0, (edge || !ADAPTIVE) && n > 1u);
    return out;
}

// The second pass, over the pixels the first marked: the mean of the n x n samples
// (and the share of them that see the pupil or a glint) in place of the centre
// sample. The label (alpha) stays the centre sample's.
@fragment
fn fs_samples(params: Params) -> @location(0) vec4<f32> {
    U = params;
    let centre = vec2<f32>(f32(u32(U.frag.x)), f32(u32(U.frag.y)));
    let n = SAMPLES;
    let spread = U.optics.w;
    var sum = 0.0;
    var pupil = 0.0;
    var glint = 0.0;
    for (var j = 0u; j < n; j++) {
        for (var i = 0u; i < n; i++) {
            let hit = shade(U.cam_pos.xyz, ray(centre, sample_offset(i, j, n, spread)));
            sum += hit.value;
            pupil += select(0.0, 1.0, hit.label == PUPIL);
            glint += hit.glint;
        }
    }
    let k = f32(n * n);
    return vec4<f32>(finish(sum, k, centre), pupil / k, glint / k, 0.0);
}
