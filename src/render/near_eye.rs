//! Near-eye IR images on the GPU (a full-screen fragment pass, `eye.wgsl`), with the
//! same geometry as the analytic ground truth in [`super::eye`].

use super::eye::{EyeCamera, EyeState};
use super::gpu::{uniform_buffer, RenderError, Renderer};
use bytemuck::{Pod, Zeroable};
use serde::{Deserialize, Serialize};

/// Imaging settings of a near-eye camera.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NearEyeSettings {
    /// Samples along each axis of a pixel that an edge crosses (anti-aliasing); other
    /// pixels take one sample at their centre.
    pub samples: u32,
    /// Whether only pixels an edge crosses take the samples (see `eye.wgsl`); false
    /// samples every pixel, for a reference render.
    pub adaptive: bool,
    /// Footprint of an edge pixel's samples in pixels (above 1 blurs edges like
    /// defocus).
    pub blur_spread_px: f64,
    pub exposure: f64,
    /// Read-noise standard deviation (fraction of full scale).
    pub noise_sigma: f64,
    pub glint_gain: f64,
    /// Radius of an LED's emitting area.
    pub led_radius_m: f64,
    pub noise_seed: u32,
}

impl Default for NearEyeSettings {
    fn default() -> Self {
        NearEyeSettings {
            samples: 2,
            adaptive: true,
            blur_spread_px: 1.5,
            exposure: 1.6,
            noise_sigma: 0.01,
            glint_gain: 2.0,
            led_radius_m: 0.0008,
            noise_seed: 1,
        }
    }
}

/// A rendered near-eye image with per-pixel coverage (for evaluation only).
#[derive(Clone, Debug)]
pub struct NearEyeImage {
    pub width: u32,
    pub height: u32,
    /// Grey level in [0, 1].
    pub intensity: Vec<f32>,
    /// Share of each pixel's samples that saw the pupil / a glint.
    pub pupil_coverage: Vec<f32>,
    pub glint_coverage: Vec<f32>,
    /// Surface seen by the pixel's central sample: 1 skin, 2 lash, 3 sclera, 4 iris, 5 pupil.
    pub labels: Vec<u8>,
}

impl NearEyeImage {
    pub fn to_u8(&self) -> Vec<u8> {
        self.intensity
            .iter()
            .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            .collect()
    }
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct EyeUniform {
    cam_x: [f32; 4],
    cam_y: [f32; 4],
    cam_z: [f32; 4],
    cam_pos: [f32; 4],
    intr: [f32; 4],
    dims: [u32; 4],
    eye: [f32; 4],
    cornea: [f32; 4],
    pupil: [f32; 4],
    axis: [f32; 4],
    lid: [f32; 4],
    optics: [f32; 4],
    misc: [f32; 4],
    lidf: [f32; 4],
    iris_u: [f32; 4],
    iris_v: [f32; 4],
    leds: [[f32; 4]; 4],
}

pub(super) struct EyePipeline {
    module: wgpu::ShaderModule,
    layout: wgpu::PipelineLayout,
    /// The two passes' pipelines per number of samples per axis and sampling
    /// (adaptive or not): a loop bound and a branch, fixed when the pipeline is made
    /// (see `eye.wgsl`).
    pipelines: Vec<((u32, bool), Passes)>,
    uniform: wgpu::Buffer,
    /// The uniform's bind group, made once.
    bind: wgpu::BindGroup,
    target: Option<Target>,
}

/// What a near-eye image is drawn into and read back from, for one size.
struct Target {
    color: wgpu::Texture,
    /// The first pass's marks.
    marks: wgpu::Texture,
    readback: wgpu::Buffer,
    dims: (u32, u32),
    /// Bytes of a row in the readback buffer.
    row: u32,
}

/// The near-eye image's two passes: every pixel's centre sample, marking (in a depth
/// buffer) the pixels that an edge crosses, and the n x n samples of those pixels
/// (none at one sample a pixel).
#[derive(Clone)]
struct Passes {
    centre: wgpu::RenderPipeline,
    samples: Option<wgpu::RenderPipeline>,
}

const EYE_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
/// The first pass's marks: depth 0 where a pixel takes the samples, 1 where not.
const MARK_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth16Unorm;

/// The values the near-eye shader's vertex stage hands its fragment stage (`Params`
/// in `eye.wgsl`): the device must allow as many inter-stage variables.
pub(super) const EYE_INTER_STAGE_VARIABLES: u32 = 19;

impl EyePipeline {
    pub(super) fn new(device: &wgpu::Device) -> Self {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("eye.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("eye.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("eye"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                // Read by the vertex shader, which hands it on as flat inputs.
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("eye"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let uniform = uniform_buffer(device, "eye-uniform", std::mem::size_of::<EyeUniform>());
        let bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("eye"),
            layout: &layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: uniform.as_entire_binding(),
            }],
        });
        EyePipeline {
            module,
            layout: pl,
            pipelines: Vec::new(),
            uniform,
            bind,
            target: None,
        }
    }

    /// The passes for `samples` per axis, sampling adaptively or not, made on first
    /// use.
    fn pipeline(
        &mut self,
        device: &wgpu::Device,
        samples: u32,
        adaptive: bool,
    ) -> Result<Passes, RenderError> {
        let key = (samples, adaptive);
        if let Some((_, p)) = self.pipelines.iter().find(|(k, _)| *k == key) {
            return Ok(p.clone());
        }
        // Full-screen fragment passes (on lavapipe as fast as the same code as a
        // compute shader, and simpler to read back).
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let constants = [
            ("SAMPLES", samples as f64),
            ("ADAPTIVE", if adaptive { 1.0 } else { 0.0 }),
        ];
        let make = |entry: &str, depth: wgpu::DepthStencilState, writes: wgpu::ColorWrites| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(entry),
                layout: Some(&self.layout),
                vertex: wgpu::VertexState {
                    module: &self.module,
                    entry_point: Some("vs_full"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: Some(depth),
                multisample: wgpu::MultisampleState::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &self.module,
                    entry_point: Some(entry),
                    compilation_options: wgpu::PipelineCompilationOptions {
                        constants: &constants,
                        ..Default::default()
                    },
                    targets: &[Some(wgpu::ColorTargetState {
                        format: EYE_FORMAT,
                        blend: None,
                        write_mask: writes,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let marks = |write: bool, compare: wgpu::CompareFunction| wgpu::DepthStencilState {
            format: MARK_FORMAT,
            depth_write_enabled: Some(write),
            depth_compare: Some(compare),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        let p = Passes {
            // Writes every pixel and its mark.
            centre: make(
                "fs_eye",
                marks(true, wgpu::CompareFunction::Always),
                wgpu::ColorWrites::ALL,
            ),
            // Runs where the mark is 0 (the full-screen triangle's depth), and keeps
            // the first pass's label.
            samples: (samples > 1).then(|| {
                make(
                    "fs_samples",
                    marks(false, wgpu::CompareFunction::Equal),
                    wgpu::ColorWrites::COLOR,
                )
            }),
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Device(e.to_string()));
        }
        self.pipelines.push((key, p.clone()));
        Ok(p)
    }
}

fn mm3(p: &nalgebra::Point3<f64>, w: f64) -> [f32; 4] {
    [
        (p.x * 1e3) as f32,
        (p.y * 1e3) as f32,
        (p.z * 1e3) as f32,
        w as f32,
    ]
}

fn v4(v: &nalgebra::Vector3<f64>, w: f64) -> [f32; 4] {
    [v.x as f32, v.y as f32, v.z as f32, w as f32]
}

impl Renderer {
    /// Renders what near-eye camera `cam` sees of `eye`.
    pub fn render_near_eye(
        &mut self,
        cam: &EyeCamera,
        eye: &EyeState,
        s: &NearEyeSettings,
    ) -> Result<NearEyeImage, RenderError> {
        let k = cam.intrinsics;
        if k.width == 0 || k.height == 0 || k.width > 4096 || k.height > 4096 {
            return Err(RenderError::Camera {
                what: format!("near-eye {}x{}", k.width, k.height),
                why: "size must be between 1 and 4096 pixels".into(),
            });
        }
        if cam.leds.len() > 4 {
            return Err(RenderError::Camera {
                what: "near-eye LEDs".into(),
                why: format!("at most 4 LEDs per camera, got {}", cam.leds.len()),
            });
        }
        let (device, queue) = (self.device().clone(), self.queue().clone());
        if self.eye_pipeline.is_none() {
            let p = self.checked(EyePipeline::new)?;
            self.eye_pipeline = Some(p);
        }
        let pipe = self.eye_pipeline.as_mut().expect("made");
        let samples = s.samples.clamp(1, 8);
        let pipeline = pipe.pipeline(&device, samples, s.adaptive)?;
        let r = cam.head_from_camera.rotation.to_rotation_matrix();
        let m = r.matrix();
        let p = &eye.params;
        // Four LEDs of weight 1, or fewer and the rest of weight 0 (placed on the
        // first, or far off, so that their terms stay finite).
        let spare = cam
            .leds
            .first()
            .map(|l| mm3(l, 0.0))
            .unwrap_or([0.0, 0.0, 1e4, 0.0]);
        let mut leds = [spare; 4];
        for (i, l) in cam.leds.iter().enumerate() {
            leds[i] = mm3(l, 1.0);
        }
        // The iris fibres' angle is measured about the optical axis from these two.
        let iris_u = eye.optical_axis.cross(&nalgebra::Vector3::z()).normalize();
        let iris_v = eye.optical_axis.cross(&iris_u);
        let u = EyeUniform {
            cam_x: v4(&m.column(0).into_owned(), 0.0),
            cam_y: v4(&m.column(1).into_owned(), 0.0),
            cam_z: v4(&m.column(2).into_owned(), 0.0),
            cam_pos: mm3(
                &nalgebra::Point3::from(cam.head_from_camera.translation.vector),
                1.0,
            ),
            intr: [k.fx as f32, k.fy as f32, k.cx as f32, k.cy as f32],
            dims: [k.width, k.height, samples, s.noise_seed],
            eye: mm3(&eye.center, p.eyeball_radius_m * 1e3),
            cornea: mm3(&eye.cornea_center(), p.cornea_radius_m * 1e3),
            pupil: mm3(&eye.pupil_center(), p.pupil_radius_m * 1e3),
            axis: v4(&eye.optical_axis, p.iris_radius_m * 1e3),
            lid: [
                (p.lid_radius_m * 1e3) as f32,
                p.upper_lid_deg as f32,
                p.lower_lid_deg as f32,
                p.openness as f32,
            ],
            optics: [
                p.refractive_index as f32,
                s.exposure as f32,
                s.noise_sigma as f32,
                s.blur_spread_px as f32,
            ],
            misc: [
                cam.leds.len() as f32,
                s.glint_gain as f32,
                (s.led_radius_m * 1e3) as f32,
                (p.iris_seed % 1000) as f32,
            ],
            lidf: [
                p.upper_lid_follow as f32,
                p.lower_lid_follow as f32,
                eye.gaze_elevation_deg() as f32,
                0.0,
            ],
            iris_u: v4(&iris_u, 0.0),
            iris_v: v4(&iris_v, 0.0),
            leds,
        };
        queue.write_buffer(&pipe.uniform, 0, bytemuck::bytes_of(&u));
        let dims = (k.width, k.height);
        if pipe.target.as_ref().map(|t| t.dims != dims).unwrap_or(true) {
            let usage = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
            let tex = super::gpu::texture(&device, "eye", EYE_FORMAT, usage, k.width, k.height);
            let marks = super::gpu::texture(
                &device,
                "eye-marks",
                MARK_FORMAT,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
                k.width,
                k.height,
            );
            let row = super::gpu::padded_row(k.width, 4);
            let readback =
                super::gpu::readback_buffer(&device, "eye-readback", row as u64 * k.height as u64);
            pipe.target = Some(Target {
                color: tex,
                marks,
                readback,
                dims,
                row,
            });
        }
        let Target {
            color: tex,
            marks,
            readback,
            row,
            ..
        } = pipe.target.as_ref().expect("made");
        let view = tex.create_view(&Default::default());
        let marks_view = marks.create_view(&Default::default());
        let row = *row;
        let bind = &pipe.bind;
        let mut enc = device.create_command_encoder(&Default::default());
        // The centre samples and marks, then (with more than one sample a pixel) the
        // marked pixels' samples over them.
        let second = pipeline.samples.as_ref();
        for (i, p) in std::iter::once(&pipeline.centre).chain(second).enumerate() {
            let first = i == 0;
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some(if first { "eye" } else { "eye-samples" }),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &view,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: if first {
                            wgpu::LoadOp::Clear(wgpu::Color::BLACK)
                        } else {
                            wgpu::LoadOp::Load
                        },
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &marks_view,
                    depth_ops: Some(wgpu::Operations {
                        load: if first {
                            wgpu::LoadOp::Clear(1.0)
                        } else {
                            wgpu::LoadOp::Load
                        },
                        store: if first {
                            wgpu::StoreOp::Store
                        } else {
                            wgpu::StoreOp::Discard
                        },
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(p);
            pass.set_bind_group(0, bind, &[]);
            pass.draw(0..3, 0..1);
        }
        super::gpu::copy_to_buffer(&mut enc, tex, readback, 0, row);
        queue.submit([enc.finish()]);
        super::gpu::map_blocking(&device, readback)?;
        let img = {
            let data = readback
                .get_mapped_range(..)
                .map_err(|e| RenderError::Readback(e.to_string()))?;
            let (w, n) = (k.width as usize, k.width as usize * k.height as usize);
            let mut img = NearEyeImage {
                width: k.width,
                height: k.height,
                intensity: Vec::with_capacity(n),
                pupil_coverage: Vec::with_capacity(n),
                glint_coverage: Vec::with_capacity(n),
                labels: Vec::with_capacity(n),
            };
            // A channel at a time, each row an exact-size extend: a third of the time
            // of four pushes a pixel (0.26 against 0.76 ms at 400x400).
            for y in 0..k.height as usize {
                let start = y * row as usize;
                let px = &data[start..start + w * 4];
                let level = |c: usize| px.chunks_exact(4).map(move |p| p[c] as f32 / 255.0);
                img.intensity.extend(level(0));
                img.pupil_coverage.extend(level(1));
                img.glint_coverage.extend(level(2));
                img.labels.extend(px.chunks_exact(4).map(|p| p[3]));
            }
            img
        };
        readback.unmap();
        // Let the device retire this frame's command buffers now.
        let _ = device.poll(wgpu::PollType::Poll);
        self.take_error()?;
        Ok(img)
    }
}

#[cfg(test)]
mod tests {
    /// What `Renderer::new` asks the device for must be what the shader hands on: one
    /// inter-stage variable per `@location` of `Params` in `eye.wgsl`.
    #[test]
    fn the_inter_stage_count_is_the_shaders() {
        let locations = crate::render::gpu::tests::locations_in(include_str!("eye.wgsl"), "Params");
        assert_eq!(
            locations,
            super::EYE_INTER_STAGE_VARIABLES,
            "eye.wgsl's Params has {locations} locations"
        );
    }
}
