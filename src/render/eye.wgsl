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
    misc: vec4<f32>,       // led count (= LEDS), glint gain, led radius, iris seed
    lidf: vec4<f32>,       // upper follow, lower follow, gaze elevation deg
    leds: array<vec4<f32>, 4>,
};

// A uniform buffer: lavapipe (Mesa 22.3) reads a storage buffer lane by lane, which
// made this shader more than three times slower. Lavapipe also compiles a variant of
// a shader for each new value of a uniform that decides a branch or a loop's end by
// itself (keeping each, about 2 MB), so no branch or loop here may depend on `u`
// alone: the loops' counts are the pipeline constants below, fixed per pipeline.
@group(0) @binding(0) var<uniform> u: EyeUniform;

// Samples per pixel along each axis, and the number of LEDs.
override SAMPLES: u32 = 2u;
override LEDS: u32 = 4u;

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

fn ray_sphere(o: vec3<f32>, d: vec3<f32>, c: vec3<f32>, r: f32) -> f32 {
    let oc = o - c;
    let b = dot(oc, d);
    let disc = b * b - (dot(oc, oc) - r * r);
    if (disc < 0.0) { return -1.0; }
    return -b - sqrt(disc);
}

fn lid_open(p: vec3<f32>) -> vec2<f32> {
    // Returns (inside fissure as 0/1, lash darkness).
    let v = p - u.eye.xyz;
    let az = degrees(atan2(v.y, v.x));
    let el = degrees(asin(clamp(v.z / length(v), -1.0, 1.0)));
    let s = (az / 45.0) * (az / 45.0);
    let up = u.lid.y * (1.0 - s) + u.lidf.x * u.lidf.z;
    let lo = u.lid.z * (1.0 - s) + u.lidf.y * u.lidf.z;
    let mid = 0.5 * (up + lo) - 4.0;
    let o = clamp(u.lid.w, 0.0, 1.0);
    let upper = mid + (up - mid) * o;
    let lower = mid + (lo - mid) * o;
    let inside = select(0.0, 1.0, el < upper && el > lower);
    // Lashes hang from the upper margin into the fissure.
    var lash = 0.0;
    let below = upper - el;
    if (inside > 0.5 && below < 2.2 && below > 0.0) {
        let strand = hash2(vec2<f32>(floor(az * 2.5), 7.0));
        if (strand > 0.55 && below < 2.2 * strand) { lash = 1.0; }
    }
    return vec2<f32>(inside, lash);
}

fn irradiance(x: vec3<f32>, n: vec3<f32>) -> f32 {
    var e = 0.0;
    for (var i = 0u; i < LEDS; i++) {
        let l = u.leds[i].xyz - x;
        let d2 = dot(l, l);
        e += max(dot(n, l * inverseSqrt(d2)), 0.0) * 250.0 / d2;
    }
    return e;
}

struct Hit {
    value: f32,
    label: u32,
    glint: f32,
};

// Lavapipe runs a fragment shader's branches under lane masks, each lane through every
// branch its group takes, so the lid test and the LEDs' irradiance, the costly parts, are
// done once per sample: each surface sets the point lit, its normal and the terms of its
// value, k * irradiance + c + c2.
fn shade(o: vec3<f32>, d: vec3<f32>) -> Hit {
    var h: Hit;
    h.glint = 0.0;
    let ambient = 0.04;
    let axis = u.axis.xyz;
    // The lids are a shell hugging the eyeball; the cornea bulges through
    // the fissure between them. Whichever is met first decides.
    let t_lid = ray_sphere(o, d, u.eye.xyz, u.lid.x);
    var tc = ray_sphere(o, d, u.cornea.xyz, u.cornea.w);
    let s = o + d * tc;
    let on_cap = tc > 0.0 && length(s - u.eye.xyz) >= u.eye.w;
    if (!on_cap) { tc = -1.0; }
    let bulge_first = tc > 0.0 && (t_lid < 0.0 || tc < t_lid);
    if (!bulge_first && t_lid <= 0.0) {
        h.value = 0.3 + ambient;
        h.label = SKIN;
        return h;
    }
    let lp = select(o + d * t_lid, s, bulge_first);
    let lid = lid_open(lp);
    var p = lp;
    var n = normalize(lp - u.eye.xyz);
    var k = 0.0;
    var c = ambient;
    var c2 = 0.0;
    h.label = SKIN;
    if (lid.y > 0.5) {
        k = 0.05;
        c = 0.02;
        h.label = LASH;
    } else if (lid.x < 0.5) {
        let tex = 0.9 + 0.2 * hash2(floor(lp.yz * 4.0));
        k = 0.35 * tex;
    } else if (tc > 0.0) {
        p = s;
        n = (s - u.cornea.xyz) / u.cornea.w;
        // Glints: the reflected ray passing near an LED.
        let r = reflect(d, n);
        var g = 0.0;
        for (var i = 0u; i < LEDS; i++) {
            let to_l = u.leds[i].xyz - s;
            let along = dot(to_l, r);
            if (along > 0.0) {
                let miss = length(to_l - r * along);
                let sigma = u.misc.z;
                g += exp(-(miss * miss) / (sigma * sigma));
            }
        }
        let rd = refract(d, n, 1.0 / u.optics.x);
        let denom = dot(rd, axis);
        var base = 0.55;
        var label = SCLERA;
        if (abs(denom) > 1e-6) {
            let tp = dot(u.pupil.xyz - s, axis) / denom;
            let q = s + rd * tp;
            let rq = length(q - u.pupil.xyz);
            if (rq < u.pupil.w) {
                base = 0.03;
                label = PUPIL;
            } else if (rq < u.axis.w) {
                // Radial fibres and a darker collarette.
                let rel = q - u.pupil.xyz;
                let b1 = normalize(cross(axis, vec3<f32>(0.0, 0.0, 1.0)));
                let b2 = cross(axis, b1);
                let ang = atan2(dot(rel, b2), dot(rel, b1));
                let fib = hash2(vec2<f32>(floor(ang * 40.0), u.misc.w));
                let ring = smoothstep(u.pupil.w, u.pupil.w + 0.8, rq);
                base = (0.26 + 0.14 * fib) * (0.75 + 0.25 * ring);
                label = IRIS;
            }
        }
        k = base;
        c2 = u.misc.y * g;
        h.label = label;
        h.glint = select(0.0, 1.0, g > 0.5);
    } else {
        let te = ray_sphere(o, d, u.eye.xyz, u.eye.w);
        if (te > 0.0) {
            p = o + d * te;
            n = normalize(p - u.eye.xyz);
            let vein = hash2(floor(p.yz * 3.0));
            k = 0.5 + 0.1 * vein;
            h.label = SCLERA;
        }
    }
    h.value = k * irradiance(p, n) + c + c2;
    return h;
}

fn gauss(seed: vec2<f32>) -> f32 {
    let u1 = max(hash2(seed), 1e-6);
    let u2 = hash2(seed + vec2<f32>(17.3, 91.7));
    return sqrt(-2.0 * log(u1)) * cos(6.2831853 * u2);
}

@vertex
fn vs_full(@builtin(vertex_index) i: u32) -> @builtin(position) vec4<f32> {
    // One triangle covering the whole target.
    let x = f32((i << 1u) & 2u) * 2.0 - 1.0;
    let y = f32(i & 2u) * 2.0 - 1.0;
    return vec4<f32>(x, y, 0.0, 1.0);
}

@fragment
fn fs_eye(@builtin(position) frag: vec4<f32>) -> @location(0) vec4<f32> {
    let gid = vec2<u32>(u32(frag.x), u32(frag.y));
    let n = SAMPLES;
    let spread = u.optics.w;
    var sum = 0.0;
    var pupil = 0.0;
    var glint = 0.0;
    var label = 0u;
    for (var j = 0u; j < n; j++) {
        for (var i = 0u; i < n; i++) {
            let off = (vec2<f32>(f32(i), f32(j)) + 0.5) / f32(n) - 0.5;
            let px = vec2<f32>(f32(gid.x), f32(gid.y)) + off * spread;
            let dc = normalize(vec3<f32>((px.x - u.intr.z) / u.intr.x, (px.y - u.intr.w) / u.intr.y, 1.0));
            let d = normalize(u.cam_x.xyz * dc.x + u.cam_y.xyz * dc.y + u.cam_z.xyz * dc.z);
            let hit = shade(u.cam_pos.xyz, d);
            sum += hit.value;
            pupil += select(0.0, 1.0, hit.label == PUPIL);
            glint += hit.glint;
            if (i == n / 2u && j == n / 2u) { label = hit.label; }
        }
    }
    let k = f32(n * n);
    var v = u.optics.y * sum / k;
    // Sensor noise: read noise plus shot noise.
    let seed = vec2<f32>(f32(gid.x) + f32(u.dims.w % 1000u) * 0.37, f32(gid.y) + f32(u.dims.w / 1000u) * 0.61);
    v += gauss(seed) * u.optics.z * (1.0 + 2.0 * sqrt(max(v, 0.0)));
    return vec4<f32>(clamp(v, 0.0, 1.0), pupil / k, glint / k, f32(label) / 255.0);
}
