//! The wgpu device, pipelines and offscreen targets.

use super::{Camera, Light};
use crate::assets::mesh::TriMesh;
use crate::assets::Material;
use crate::math::Pose;
use bytemuck::{Pod, Zeroable};
use nalgebra::{Matrix4, Point3, Vector3};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RenderError {
    #[error(
        "no usable GPU adapter ({0}); on a headless Linux machine install Mesa's Vulkan drivers \
         (Debian/Ubuntu: `apt-get install mesa-vulkan-drivers`) for the lavapipe CPU adapter"
    )]
    NoAdapter(String),
    #[error("the GPU device could not be created: {0}")]
    Device(String),
    #[error("reading the frame back failed: {0}")]
    Readback(String),
    #[error("camera {what}: {why}")]
    Camera { what: String, why: String },
}

/// One mesh placed in the world. It must be closed and wound counter-clockwise seen
/// from outside, as `TriMesh`'s shapes are: the camera's passes draw no back faces.
#[derive(Clone, Debug)]
pub struct Instance {
    pub mesh: Arc<TriMesh>,
    pub world_from_mesh: Pose,
    /// Linear RGB albedo.
    pub color: [f32; 3],
    /// Written to the id image; 0 is reserved for "nothing".
    pub id: u32,
    pub material: Material,
    /// Seeds the procedural texture.
    pub texture_seed: u32,
}

/// A rendered frame, row-major from the top-left pixel.
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// RGBA8, sRGB-encoded.
    pub color: Vec<u8>,
    /// Noise-free depth along the optical axis (m); 0 where nothing was hit.
    pub depth_m: Vec<f32>,
    /// Instance id per pixel; 0 where nothing was hit.
    pub ids: Vec<u32>,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Vertex {
    position: [f32; 3],
    normal: [f32; 3],
    color: [f32; 3],
    tag: [u32; 3],
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct FrameUniform {
    clip_from_world: [[f32; 4]; 4],
    light_clip_from_world: [[f32; 4]; 4],
    camera_pos: [f32; 4],
    camera_forward: [f32; 4],
    light_dir: [f32; 4],
    params: [f32; 4],
}

const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_M_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Float;
const ID_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::R32Uint;
const ZBUF_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
const SHADOW_SIZE: u32 = 1024;
/// How far along its normal a point is moved before its shadow lookup (against acne).
const SHADOW_NORMAL_OFFSET_M: f64 = 0.002;

struct Targets {
    width: u32,
    height: u32,
    color: wgpu::Texture,
    depth_m: wgpu::Texture,
    ids: wgpu::Texture,
    zbuf: wgpu::Texture,
    readback: wgpu::Buffer,
    padded_row: u32,
}

/// The offscreen renderer. Create once; render many frames.
pub struct Renderer {
    /// The first validation error the device reported outside a scope.
    errors: std::sync::Arc<std::sync::Mutex<Option<String>>>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::RenderPipeline,
    shadow_pipeline: wgpu::RenderPipeline,
    far_pipeline: wgpu::RenderPipeline,
    bind_layout: wgpu::BindGroupLayout,
    shadow_layout: wgpu::BindGroupLayout,
    uniform: wgpu::Buffer,
    shadow: wgpu::Texture,
    sampler: wgpu::Sampler,
    vertices: Option<(wgpu::Buffer, u64)>,
    targets: Option<Targets>,
    pub(super) eye_pipeline: Option<super::near_eye::EyePipeline>,
    /// Whether the light's depth pass draws only the shadow map's texels that the
    /// camera's pixels can look up (false: all of them, for tests to compare).
    pub(crate) crop_shadows: bool,
    pub adapter_name: String,
    pub backend: String,
}

fn to_cols(m: &Matrix4<f64>) -> [[f32; 4]; 4] {
    let mut out = [[0.0f32; 4]; 4];
    for (c, col) in out.iter_mut().enumerate() {
        for (r, v) in col.iter_mut().enumerate() {
            *v = m[(r, c)] as f32;
        }
    }
    out
}

impl Renderer {
    /// Opens the default adapter (or the one `WGPU_BACKEND`/`WGPU_ADAPTER_NAME` pick).
    pub fn new() -> Result<Self, RenderError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            apply_limit_buckets: false,
        }))
        .map_err(|e| RenderError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        // OpenGL adapters (the llvmpipe fallback wgpu takes where Vulkan is missing)
        // cannot render to every format the renderer writes: say so now, not as a
        // pipeline validation error later.
        for format in [COLOR_FORMAT, DEPTH_M_FORMAT, ID_FORMAT] {
            let usages = adapter.get_texture_format_features(format).allowed_usages;
            if !usages.contains(wgpu::TextureUsages::RENDER_ATTACHMENT) {
                return Err(RenderError::NoAdapter(format!(
                    "the adapter found, {} on {:?}, cannot render to {format:?}",
                    info.name, info.backend
                )));
            }
        }
        let what = format!("{} on {:?}", info.name, info.backend);
        let limits = required_limits(&adapter.limits(), &what)?;
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("gazegrasp"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| RenderError::Device(e.to_string()))?;

        // Validation errors become our errors, not panics.
        let errors: std::sync::Arc<std::sync::Mutex<Option<String>>> = Default::default();
        let sink = errors.clone();
        device.on_uncaptured_error(std::sync::Arc::new(move |e: wgpu::Error| {
            if let Ok(mut slot) = sink.lock() {
                slot.get_or_insert_with(|| e.to_string());
            }
        }));
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("scene.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("scene.wgsl").into()),
        });
        let bind_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("frame"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX | wgpu::ShaderStages::FRAGMENT,
                // A uniform buffer: lavapipe (Mesa 22.3) reads storage buffers lane by
                // lane, which made the scene pass twice as slow. Lavapipe compiles (and
                // keeps, about 2 MB each) a shader variant for each new value of a uniform
                // that alone decides a branch or a loop's end, which once exhausted 24 GB in
                // a study: `scene.wgsl` must have none (tests/render_memory.rs checks).
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let shadow_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("shadow-map"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Depth,
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Comparison),
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("scene"),
            bind_group_layouts: &[Some(&bind_layout), Some(&shadow_layout)],
            immediate_size: 0,
        });
        let shadow_only_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("shadow"),
            bind_group_layouts: &[Some(&bind_layout)],
            immediate_size: 0,
        });
        let attributes =
            wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x3, 3 => Uint32x3];
        let vertex_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<Vertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &attributes,
        };
        // The light's pass draws both sides of every triangle. The camera's passes
        // draw front faces alone: every mesh is closed and wound counter-clockwise seen
        // from outside (see `TriMesh`, and the test in scene.rs), so a back face is
        // always hidden behind a front one. Culling them leaves every pixel as it was
        // and took about a tenth off an RGB-D frame on lavapipe.
        let primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            cull_mode: None,
            ..Default::default()
        };
        let camera_primitive = wgpu::PrimitiveState {
            cull_mode: Some(wgpu::Face::Back),
            ..primitive
        };
        let depth = |compare, bias| {
            Some(wgpu::DepthStencilState {
                format: ZBUF_FORMAT,
                depth_write_enabled: Some(true),
                depth_compare: Some(compare),
                stencil: wgpu::StencilState::default(),
                bias,
            })
        };
        // Pipelines that write depth alone.
        let depth_only =
            |label, entry_point, buffers: &[Option<wgpu::VertexBufferLayout>], compare, bias| {
                device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some(label),
                    layout: Some(&shadow_only_layout),
                    vertex: wgpu::VertexState {
                        module: &module,
                        entry_point: Some(entry_point),
                        compilation_options: Default::default(),
                        buffers,
                    },
                    primitive,
                    depth_stencil: depth(compare, bias),
                    multisample: wgpu::MultisampleState::default(),
                    fragment: None,
                    multiview_mask: None,
                    cache: None,
                })
            };
        // The light's pass.
        let shadow_pipeline = depth_only(
            "shadow",
            "vs_shadow",
            &[Some(vertex_layout.clone())],
            wgpu::CompareFunction::Less,
            wgpu::DepthBiasState {
                constant: 2,
                slope_scale: 2.0,
                clamp: 0.0,
            },
        );
        // Depth 1 over the shadow map's window, in place of a clear of the whole map
        // (a tenth of it, and 6-8 % of an RGB-D frame on lavapipe): texels outside the
        // window are never looked up (see `shadow_window`), so what they hold from
        // earlier frames does not matter.
        let far_pipeline = depth_only(
            "shadow-far",
            "vs_far",
            &[],
            wgpu::CompareFunction::Always,
            Default::default(),
        );
        // The camera's pass. `render` draws the instances nearest first, so that
        // lavapipe's early depth test drops most hidden fragments before they are
        // shaded (see there).
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("scene"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[Some(vertex_layout.clone())],
            },
            primitive: camera_primitive,
            depth_stencil: depth(wgpu::CompareFunction::Less, Default::default()),
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[
                    Some(COLOR_FORMAT.into()),
                    Some(DEPTH_M_FORMAT.into()),
                    Some(ID_FORMAT.into()),
                ],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniform = uniform_buffer(&device, "frame", std::mem::size_of::<FrameUniform>());
        let shadow = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("shadow"),
            size: wgpu::Extent3d {
                width: SHADOW_SIZE,
                height: SHADOW_SIZE,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: ZBUF_FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let sampler = device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some("shadow"),
            compare: Some(wgpu::CompareFunction::LessEqual),
            mag_filter: wgpu::FilterMode::Linear,
            min_filter: wgpu::FilterMode::Linear,
            ..Default::default()
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Device(format!(
                "the {:?} adapter `{}` cannot run the scene pipeline: {e}",
                info.backend, info.name
            )));
        }
        Ok(Renderer {
            errors,
            device,
            queue,
            pipeline,
            shadow_pipeline,
            far_pipeline,
            bind_layout,
            shadow_layout,
            uniform,
            shadow,
            sampler,
            vertices: None,
            targets: None,
            eye_pipeline: None,
            crop_shadows: true,
            adapter_name: info.name,
            backend: format!("{:?}", info.backend),
        })
    }

    /// Runs `f` inside a validation error scope.
    pub(super) fn checked<T>(&self, f: impl FnOnce(&wgpu::Device) -> T) -> Result<T, RenderError> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f(&self.device);
        match pollster::block_on(scope.pop()) {
            Some(e) => Err(RenderError::Device(e.to_string())),
            None => Ok(out),
        }
    }

    /// Fails if the device reported an error since the last check.
    pub(super) fn take_error(&self) -> Result<(), RenderError> {
        match self.errors.lock().ok().and_then(|mut e| e.take()) {
            Some(e) => Err(RenderError::Device(e)),
            None => Ok(()),
        }
    }

    pub(super) fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub(super) fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }

    fn targets(&mut self, width: u32, height: u32) -> &Targets {
        let stale = self
            .targets
            .as_ref()
            .map(|t| t.width != width || t.height != height)
            .unwrap_or(true);
        if stale {
            let d = &self.device;
            let tex = |label, format, usage| texture(d, label, format, usage, width, height);
            let out = wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC;
            // All three outputs are 4 bytes a pixel.
            let padded_row = padded_row(width, 4);
            self.targets = Some(Targets {
                width,
                height,
                color: tex("color", COLOR_FORMAT, out),
                depth_m: tex("depth_m", DEPTH_M_FORMAT, out),
                ids: tex("ids", ID_FORMAT, out),
                zbuf: tex("zbuf", ZBUF_FORMAT, wgpu::TextureUsages::RENDER_ATTACHMENT),
                readback: readback_buffer(d, "readback", 3 * padded_row as u64 * height as u64),
                padded_row,
            });
        }
        self.targets.as_ref().expect("just made")
    }

    /// Renders the instances seen by `camera`.
    pub fn render(
        &mut self,
        camera: &Camera,
        instances: &[Instance],
        light: &Light,
    ) -> Result<Frame, RenderError> {
        let k = camera.intrinsics;
        if k.width == 0 || k.height == 0 || k.width > 8192 || k.height > 8192 {
            return Err(RenderError::Camera {
                what: format!("{}x{}", k.width, k.height),
                why: "size must be between 1 and 8192 pixels".into(),
            });
        }
        // Vertices in the world, one buffer, one draw, the instances nearest first
        // (by their bounds' centres along the optical axis). A fragment behind one drawn
        // before it then fails the depth test before it is shaded, and the fragment
        // shader runs about once a pixel. Before, a depth pre-pass did that (the
        // triangles drawn into the depth buffer alone, then shaded where their depth
        // was equal to it), which cost more than the fragments it saved shading: the
        // two were alternated frame by frame on lavapipe and the order was 3-6 % faster
        // for the hand camera, 8-13 % for the head's, with the same images byte for byte.
        let fwd = camera.world_from_camera.rotation * Vector3::z();
        let cam = camera.world_from_camera.translation.vector;
        let empty = || {
            (
                Point3::new(f64::MAX, f64::MAX, f64::MAX),
                Point3::new(f64::MIN, f64::MIN, f64::MIN),
            )
        };
        let (mut lo, mut hi) = empty();
        let mut placed: Vec<(f64, &Instance, Vec<Point3<f64>>)> = instances
            .iter()
            .map(|inst| {
                let world: Vec<Point3<f64>> = inst
                    .mesh
                    .positions
                    .iter()
                    .map(|p| inst.world_from_mesh * p)
                    .collect();
                let (mut a, mut b) = empty();
                for p in &world {
                    a = a.inf(p);
                    b = b.sup(p);
                }
                lo = lo.inf(&a);
                hi = hi.sup(&b);
                let depth = (nalgebra::center(&a, &b).coords - cam).dot(&fwd);
                (depth, inst, world)
            })
            .collect();
        placed.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut verts: Vec<Vertex> = Vec::new();
        for (_, inst, world) in &placed {
            let m = &inst.mesh;
            let material = match inst.material {
                Material::Matte => 0,
                Material::Glossy => 1,
                Material::Dark => 2,
                Material::Transparent => 3,
            };
            for t in &m.triangles {
                for &i in t {
                    let p = world[i as usize];
                    let n = inst.world_from_mesh.rotation * m.normals[i as usize];
                    verts.push(Vertex {
                        position: [p.x as f32, p.y as f32, p.z as f32],
                        normal: [n.x as f32, n.y as f32, n.z as f32],
                        color: inst.color,
                        tag: [inst.id, material, inst.texture_seed],
                    });
                }
            }
        }
        self.targets(k.width, k.height);
        let bytes: &[u8] = bytemuck::cast_slice(&verts);
        let need = bytes.len().max(64) as u64;
        if self
            .vertices
            .as_ref()
            .map(|(_, cap)| *cap < need)
            .unwrap_or(true)
        {
            let cap = need.next_power_of_two();
            self.vertices = Some((
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("vertices"),
                    size: cap,
                    usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                cap,
            ));
        }
        let (vbuf, _) = self.vertices.as_ref().expect("allocated");
        if !bytes.is_empty() {
            self.queue.write_buffer(vbuf, 0, bytes);
        }

        // Camera and light.
        let camera_from_world = camera.world_from_camera.inverse().to_homogeneous();
        let clip_from_world = k.clip_from_camera(0.02, 20.0) * camera_from_world;
        let centre = nalgebra::center(&lo, &hi);
        let radius = if instances.is_empty() {
            1.0
        } else {
            (hi - lo).norm() * 0.5 + 0.05
        };
        let dir = Vector3::from(light.direction)
            .try_normalize(1e-9)
            .unwrap_or(-Vector3::z());
        let eye = centre - dir * (radius * 2.0);
        let up = if dir.z.abs() > 0.9 {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let light_view = Matrix4::look_at_rh(&eye, &centre, &up);
        let light_clip_from_world = light_ortho(radius) * light_view;
        // The shadow map's texels that the camera's pixels can look up: where the
        // camera's frustum, within the geometry's bounds, falls in the light's view,
        // widened by the lookup's reach (its four taps span four texels around the
        // point, moved along the normal by 2 mm first).
        let texel = 2.0 * radius / SHADOW_SIZE as f64;
        let reach = 3.0 + SHADOW_NORMAL_OFFSET_M / texel;
        let window = if instances.is_empty() {
            None
        } else if self.crop_shadows {
            shadow_window(&clip_from_world, &light_clip_from_world, &lo, &hi, reach)
        } else {
            Some([0, 0, SHADOW_SIZE, SHADOW_SIZE])
        };
        let u = FrameUniform {
            clip_from_world: to_cols(&clip_from_world),
            light_clip_from_world: to_cols(&light_clip_from_world),
            camera_pos: [cam.x as f32, cam.y as f32, cam.z as f32, 1.0],
            camera_forward: [fwd.x as f32, fwd.y as f32, fwd.z as f32, 0.0],
            light_dir: [
                dir.x as f32,
                dir.y as f32,
                dir.z as f32,
                light.intensity as f32,
            ],
            params: [
                light.ambient as f32,
                0.001,
                SHADOW_NORMAL_OFFSET_M as f32,
                0.0,
            ],
        };
        self.queue
            .write_buffer(&self.uniform, 0, bytemuck::bytes_of(&u));

        let shadow_view = self.shadow.create_view(&Default::default());
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("frame"),
            layout: &self.bind_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: self.uniform.as_entire_binding(),
            }],
        });
        let shadow_bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("shadow-map"),
            layout: &self.shadow_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(&shadow_view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        });
        let count = verts.len() as u32;
        let t = self.targets.as_ref().expect("made");
        let mut enc = self.device.create_command_encoder(&Default::default());
        let zview = t.zbuf.create_view(&Default::default());
        {
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("shadow"),
                color_attachments: &[],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &shadow_view,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Load,
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            // The rasterizer leaves out what lies outside the scissor, and the
            // texels inside come out as they would without it: the viewport, and so
            // every triangle's texels, stay the same.
            if let Some([x, y, w, h]) = window {
                pass.set_scissor_rect(x, y, w, h);
                pass.set_bind_group(0, &bind, &[]);
                pass.set_pipeline(&self.far_pipeline);
                pass.draw(0..3, 0..1);
                pass.set_pipeline(&self.shadow_pipeline);
                pass.set_vertex_buffer(0, vbuf.slice(..));
                pass.draw(0..count, 0..1);
            }
        }
        {
            let views = [
                t.color.create_view(&Default::default()),
                t.depth_m.create_view(&Default::default()),
                t.ids.create_view(&Default::default()),
            ];
            let clear = |c: wgpu::Color| wgpu::Operations {
                load: wgpu::LoadOp::Clear(c),
                store: wgpu::StoreOp::Store,
            };
            let attachments: Vec<Option<wgpu::RenderPassColorAttachment>> = views
                .iter()
                .enumerate()
                .map(|(i, v)| {
                    Some(wgpu::RenderPassColorAttachment {
                        view: v,
                        depth_slice: None,
                        resolve_target: None,
                        ops: clear(if i == 0 {
                            wgpu::Color {
                                r: 0.02,
                                g: 0.02,
                                b: 0.025,
                                a: 1.0,
                            }
                        } else {
                            wgpu::Color::TRANSPARENT
                        }),
                    })
                })
                .collect();
            let mut pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("scene"),
                color_attachments: &attachments,
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &zview,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.set_bind_group(1, &shadow_bind, &[]);
            pass.set_vertex_buffer(0, vbuf.slice(..));
            pass.draw(0..count, 0..1);
        }
        let plane = t.padded_row as u64 * t.height as u64;
        for (i, tex) in [&t.color, &t.depth_m, &t.ids].into_iter().enumerate() {
            copy_to_buffer(&mut enc, tex, &t.readback, i as u64 * plane, t.padded_row);
        }
        self.queue.submit([enc.finish()]);
        let frame = read_back(&self.device, t)?;
        self.take_error()?;
        Ok(frame)
    }
}

/// The light's orthographic projection of a scene `radius` around the point it looks at
/// from `2 radius` away: depth to [0, 1], as wgpu wants.
fn light_ortho(radius: f64) -> Matrix4<f64> {
    let (n, f) = (0.01, radius * 4.0);
    Matrix4::new(
        1.0 / radius,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0 / radius,
        0.0,
        0.0,
        0.0,
        0.0,
        -1.0 / (f - n),
        -n / (f - n),
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// The texels of a `SHADOW_SIZE` shadow map (x, y, width, height; rows down from the
/// top) that hold every point of the camera's view frustum (`clip_from_world`) within
/// the box `lo`..`hi`, widened by `reach` texels; `None` where no such point is.
///
/// The frustum and the box are each six half-spaces; the corners of their
/// intersection (a convex polyhedron) are the points where three of the twelve planes
/// meet and that lie in all twelve, and its shadow under the light's orthographic
/// projection is bounded by theirs.
fn shadow_window(
    clip_from_world: &Matrix4<f64>,
    light_clip_from_world: &Matrix4<f64>,
    lo: &Point3<f64>,
    hi: &Point3<f64>,
    reach: f64,
) -> Option<[u32; 4]> {
    use nalgebra::{Matrix3, Vector4};
    // Half-spaces a . (x, y, z, 1) >= 0: the clip volume's -w <= x, y <= w, 0 <= z <= w
    // (wgpu's), and the box with a millimetre to spare.
    let row = |i: usize| clip_from_world.row(i).transpose();
    let (r0, r1, r2, r3) = (row(0), row(1), row(2), row(3));
    let m = 1e-3;
    let mut planes = vec![r3 + r0, r3 - r0, r3 + r1, r3 - r1, r2, r3 - r2];
    for axis in 0..3 {
        let mut low = Vector4::zeros();
        low[axis] = 1.0;
        low[3] = -(lo[axis] - m);
        let mut high = Vector4::zeros();
        high[axis] = -1.0;
        high[3] = hi[axis] + m;
        planes.push(low);
        planes.push(high);
    }
    // Each plane scaled so that its value at a point is a distance.
    for p in &mut planes {
        let n = p.fixed_rows::<3>(0).norm();
        if n > 0.0 {
            *p /= n;
        }
    }
    let size = SHADOW_SIZE as f64;
    let (mut tlo, mut thi) = ([f64::MAX; 2], [f64::MIN; 2]);
    let mut any = false;
    for i in 0..planes.len() {
        for j in i + 1..planes.len() {
            for k in j + 1..planes.len() {
                let (a, b, c) = (&planes[i], &planes[j], &planes[k]);
                let lhs = Matrix3::new(a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z);
                let Some(inv) = lhs.try_inverse() else {
                    continue;
                };
                let x = inv * Vector3::new(-a.w, -b.w, -c.w);
                if !x.iter().all(|v| v.is_finite()) {
                    continue;
                }
                let h = Vector4::new(x.x, x.y, x.z, 1.0);
                if planes.iter().any(|p| p.dot(&h) < -1e-6) {
                    continue;
                }
                let l = light_clip_from_world * h;
                let t = [
                    (l.x / l.w * 0.5 + 0.5) * size,
                    (0.5 - l.y / l.w * 0.5) * size,
                ];
                for d in 0..2 {
                    tlo[d] = tlo[d].min(t[d]);
                    thi[d] = thi[d].max(t[d]);
                }
                any = true;
            }
        }
    }
    if !any {
        return None;
    }
    let clamp = |v: f64| v.clamp(0.0, size) as u32;
    let (x0, y0) = (
        clamp((tlo[0] - reach).floor()),
        clamp((tlo[1] - reach).floor()),
    );
    let (x1, y1) = (
        clamp((thi[0] + reach).ceil()),
        clamp((thi[1] + reach).ceil()),
    );
    (x1 > x0 && y1 > y0).then_some([x0, y0, x1 - x0, y1 - y0])
}

/// What the renderer asks of an adapter whose limits are `adapter` (`what` names it):
/// wgpu's downlevel defaults at the adapter's texture sizes, with as many inter-stage
/// variables as the near-eye shader hands on; an error naming the limit where the adapter
/// allows fewer.
/// The scene shader's inter-stage variables: `VertexOut`'s locations in scene.wgsl (a
/// unit test counts them).
const SCENE_INTER_STAGE_VARIABLES: u32 = 10;

fn required_limits(adapter: &wgpu::Limits, what: &str) -> Result<wgpu::Limits, RenderError> {
    let downlevel = wgpu::Limits::downlevel_defaults().using_resolution(adapter.clone());
    let (eye, scene) = (
        super::near_eye::EYE_INTER_STAGE_VARIABLES,
        SCENE_INTER_STAGE_VARIABLES,
    );
    let (needs, which) = if eye >= scene {
        (eye, "near-eye")
    } else {
        (scene, "scene")
    };
    let has = adapter.max_inter_stage_shader_variables;
    if has < needs {
        return Err(RenderError::NoAdapter(format!(
            "the adapter found, {what}, passes {has} variables between shader stages, and \
             the {which} shader needs {needs}"
        )));
    }
    Ok(wgpu::Limits {
        max_inter_stage_shader_variables: needs.max(downlevel.max_inter_stage_shader_variables),
        ..downlevel
    })
}

/// A 2D texture of `width` x `height`.
pub(super) fn texture(
    device: &wgpu::Device,
    label: &str,
    format: wgpu::TextureFormat,
    usage: wgpu::TextureUsages,
    width: u32,
    height: u32,
) -> wgpu::Texture {
    device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage,
        view_formats: &[],
    })
}

/// Bytes of one row of `width` pixels of `bytes_per_px`, padded as copies need.
pub(super) fn padded_row(width: u32, bytes_per_px: u32) -> u32 {
    (width * bytes_per_px).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
        * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT
}

/// A buffer the CPU can map after copies into it.
/// A uniform buffer of `size` bytes that queue writes fill.
pub(super) fn uniform_buffer(device: &wgpu::Device, label: &str, size: usize) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: size as u64,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

pub(super) fn readback_buffer(device: &wgpu::Device, label: &str, size: u64) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// Copies a whole texture into `buffer` at `offset`, rows `padded_row` apart.
pub(super) fn copy_to_buffer(
    enc: &mut wgpu::CommandEncoder,
    tex: &wgpu::Texture,
    buffer: &wgpu::Buffer,
    offset: u64,
    padded_row: u32,
) {
    let (width, height) = (tex.width(), tex.height());
    enc.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture: tex,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset,
                bytes_per_row: Some(padded_row),
                rows_per_image: Some(height),
            },
        },
        wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
    );
}

/// Maps `buffer` for reading and waits until it is mapped (after the work
/// submitted before it).
pub(super) fn map_blocking(
    device: &wgpu::Device,
    buffer: &wgpu::Buffer,
) -> Result<(), RenderError> {
    let err = |e: String| RenderError::Readback(e);
    let (tx, rx) = std::sync::mpsc::channel();
    buffer.map_async(wgpu::MapMode::Read, .., move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| err(e.to_string()))?;
    rx.recv()
        .map_err(|e| err(e.to_string()))?
        .map_err(|e| err(e.to_string()))
}

fn read_back(device: &wgpu::Device, t: &Targets) -> Result<Frame, RenderError> {
    map_blocking(device, &t.readback)?;
    let (w, h, row) = (t.width as usize, t.height as usize, t.padded_row as usize);
    let frame = {
        let data = t
            .readback
            .get_mapped_range(..)
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let plane = |i: usize| &data[i * row * h..(i + 1) * row * h];
        // Rows without their padding, straight into typed vectors: a mapped
        // range and the padded rows start 4-byte aligned, so each row casts
        // (and one that did not would be copied).
        fn unpad<T: bytemuck::Pod>(p: &[u8], w: usize, h: usize, row: usize) -> Vec<T> {
            let mut out = Vec::with_capacity(w * h * 4 / std::mem::size_of::<T>());
            for y in 0..h {
                let src = &p[y * row..y * row + w * 4];
                match bytemuck::try_cast_slice(src) {
                    Ok(typed) => out.extend_from_slice(typed),
                    Err(_) => out.extend(bytemuck::pod_collect_to_vec::<u8, T>(src)),
                }
            }
            out
        }
        let color: Vec<u8> = unpad(plane(0), w, h, row);
        let depth_m: Vec<f32> = unpad(plane(1), w, h, row);
        let ids: Vec<u32> = unpad(plane(2), w, h, row);
        Frame {
            width: t.width,
            height: t.height,
            color,
            depth_m,
            ids,
        }
    };
    t.readback.unmap();
    Ok(frame)
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// The `@location`s of struct `name` in the WGSL source `src`.
    pub(in crate::render) fn locations_in(src: &str, name: &str) -> u32 {
        let start = src
            .find(&format!("struct {name} {{"))
            .unwrap_or_else(|| panic!("struct {name}"));
        let len = src[start..].find("};").expect("the struct's end");
        src[start..start + len].matches("@location(").count() as u32
    }

    fn light_clip() -> Matrix4<f64> {
        let view = Matrix4::look_at_rh(
            &Point3::new(-0.6, -0.4, 2.0),
            &Point3::new(0.0, 0.0, 0.0),
            &Vector3::z(),
        );
        light_ortho(1.0) * view
    }

    fn texel_of(light: &Matrix4<f64>, p: &Point3<f64>) -> [f64; 2] {
        let l = light * p.to_homogeneous();
        let size = SHADOW_SIZE as f64;
        [(l.x * 0.5 + 0.5) * size, (0.5 - l.y * 0.5) * size]
    }

    #[test]
    fn the_shadow_window_holds_every_point_the_camera_sees_in_the_box() {
        let light = light_clip();
        let (lo, hi) = (Point3::new(-0.6, -0.6, -0.05), Point3::new(0.6, 0.6, 0.3));
        let k = crate::render::Intrinsics::from_hfov(640, 480, 69.0);
        let mut rng = crate::rng::Rng::new(3);
        let mut smaller = 0;
        for case in 0..40 {
            let eye = Point3::new(
                rng.range(-0.8, 0.8),
                rng.range(-0.8, 0.8),
                rng.range(0.1, 1.2),
            );
            let target = Point3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), 0.0);
            let pose = crate::render::rig::look_at(&eye, &target).expect("pose");
            let clip = k.clip_from_camera(0.02, 20.0) * pose.inverse().to_homogeneous();
            let w = shadow_window(&clip, &light, &lo, &hi, 0.0)
                .unwrap_or_else(|| panic!("case {case}: the camera looks into the box"));
            // Points in the box that the camera sees (in front of it and inside its
            // image) fall in the window.
            let mut seen = 0;
            for _ in 0..4000 {
                let p = Point3::new(
                    rng.range(lo.x, hi.x),
                    rng.range(lo.y, hi.y),
                    rng.range(lo.z, hi.z),
                );
                let c = clip * p.to_homogeneous();
                if c.w <= 0.02 || c.x.abs() > c.w || c.y.abs() > c.w {
                    continue;
                }
                seen += 1;
                let t = texel_of(&light, &p);
                assert!(
                    t[0] >= w[0] as f64 - 1e-6
                        && t[0] <= (w[0] + w[2]) as f64 + 1e-6
                        && t[1] >= w[1] as f64 - 1e-6
                        && t[1] <= (w[1] + w[3]) as f64 + 1e-6,
                    "case {case}: {p} at texel {t:?} outside {w:?}"
                );
            }
            assert!(seen > 0, "case {case}");
            // And it lies within the box's own shadow, and is smaller than it where
            // the camera sees part of the box.
            let (mut b0, mut b1) = ([f64::MAX; 2], [f64::MIN; 2]);
            for i in 0..8 {
                let pick = |bit: usize, a: f64, b: f64| if i & bit == 0 { a } else { b };
                let c = Point3::new(
                    pick(1, lo.x, hi.x),
                    pick(2, lo.y, hi.y),
                    pick(4, lo.z, hi.z),
                );
                let t = texel_of(&light, &c);
                for d in 0..2 {
                    b0[d] = b0[d].min(t[d]);
                    b1[d] = b1[d].max(t[d]);
                }
            }
            for d in 0..2 {
                assert!(
                    w[d] as f64 >= b0[d].floor() - 1.0
                        && (w[d] + w[d + 2]) as f64 <= b1[d].ceil() + 1.0,
                    "case {case}: {w:?} beyond the box's shadow {b0:?}..{b1:?}"
                );
            }
            let area = (w[2] * w[3]) as f64 / ((b1[0] - b0[0]) * (b1[1] - b0[1]));
            if area < 0.5 {
                smaller += 1;
            }
        }
        assert!(
            smaller >= 10,
            "only {smaller} of 40 windows are under half the box's shadow"
        );
        // A camera looking away from the box sees none of it.
        let pose =
            crate::render::rig::look_at(&Point3::new(0.0, 0.0, 1.0), &Point3::new(0.0, 0.0, 3.0))
                .expect("pose");
        let clip = k.clip_from_camera(0.02, 20.0) * pose.inverse().to_homogeneous();
        assert_eq!(shadow_window(&clip, &light, &lo, &hi, 3.0), None);
    }

    #[test]
    fn cropping_the_shadow_map_changes_no_pixel() {
        use crate::render::scene::{hand_camera, light, scene_camera, SceneMeshes};
        use crate::robot::model::RobotModel;
        use crate::sim::{SimConfig, SimWorld};
        let scene = crate::scene::Scene::paper_objects().expect("scene");
        let world =
            SimWorld::new(&scene, RobotModel::panda(), SimConfig::default()).expect("world");
        let inst = SceneMeshes::new(&scene, &world).instances(&world);
        let l = light(&scene);
        let rig = crate::render::rig::Rig::default_rig().expect("rig");
        let mut cams = vec![hand_camera(&world), scene_camera(&scene, &rig)];
        let mut rng = crate::rng::Rng::new(5);
        for _ in 0..4 {
            let eye = Point3::new(
                rng.range(0.1, 0.8),
                rng.range(-0.5, 0.5),
                rng.range(0.2, 0.8),
            );
            let target = Point3::new(rng.range(0.3, 0.7), rng.range(-0.3, 0.3), 0.0);
            cams.push(Camera {
                intrinsics: crate::render::Intrinsics::from_hfov(320, 240, 69.0),
                world_from_camera: crate::render::rig::look_at(&eye, &target).expect("pose"),
            });
        }
        let mut r = Renderer::new().expect("the render tests need a GPU adapter");
        for (i, cam) in cams.iter().enumerate() {
            r.crop_shadows = true;
            let cropped = r.render(cam, &inst, &l).expect("render");
            r.crop_shadows = false;
            let full = r.render(cam, &inst, &l).expect("render");
            let moved = cropped
                .color
                .iter()
                .zip(&full.color)
                .filter(|(a, b)| a != b)
                .count();
            assert_eq!(moved, 0, "camera {i}: {moved} colour values differ");
        }
    }

    #[test]
    fn the_scene_shaders_inter_stage_count_is_its_own() {
        let locations = locations_in(include_str!("scene.wgsl"), "VertexOut");
        assert_eq!(
            locations, SCENE_INTER_STAGE_VARIABLES,
            "scene.wgsl's VertexOut"
        );
    }

    #[test]
    fn an_adapter_with_too_few_inter_stage_variables_is_a_clear_error() {
        let few = wgpu::Limits {
            max_inter_stage_shader_variables: 15,
            ..wgpu::Limits::downlevel_defaults()
        };
        let e = required_limits(&few, "gl-ish on Gl")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("gl-ish on Gl") && e.contains("passes 15 variables"),
            "{e}"
        );
        assert!(e.contains("needs 19"), "{e}");
        let many = wgpu::Limits {
            max_inter_stage_shader_variables: 31,
            ..wgpu::Limits::default()
        };
        let asked = required_limits(&many, "lavapipe").expect("enough");
        assert_eq!(asked.max_inter_stage_shader_variables, 19);
        assert_eq!(
            asked.max_texture_dimension_2d,
            many.max_texture_dimension_2d
        );
    }
}
