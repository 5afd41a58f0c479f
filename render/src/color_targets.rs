//! One user's colour-statistics resources for one frame size, made once: the stage-1 and
//! stage-2 bind groups (over the user's camera buffer, or a camera texture of their own), the
//! partials and the transfer block that the composite reads and the readback carries home,
//! and, when asked for on a device that has timestamps, the pass's start and end times.

use std::num::NonZeroU64;

use super::color_stats::{
    CameraSource, ColorStatsPass, PARAMS_BYTES, Plan, TRANSFER_BYTES, object_partials_bytes,
    partials_bytes,
};
use super::pass::Pass;
use super::plan::ViewPlan;
use super::transfer::ReduceParams;

/// Where a user's statistics live: the stage-1 and stage-2 bind groups, the partials and the
/// transfer block. Made once per user and frame size.
#[derive(Debug)]
pub(super) struct ColorStatsTargets {
    /// Whether stage 1 reads a camera texture (else a camera buffer of `pitch` pixels a row).
    textured: bool,
    pitch: u32,
    stats: wgpu::BindGroup,
    reduce: wgpu::BindGroup,
    /// Bound only; kept so that [`gpu_bytes`](Self::gpu_bytes) counts them.
    partials: wgpu::Buffer,
    object_partials: wgpu::Buffer,
    pub transfer: wgpu::Buffer,
    /// Timestamps at the start and end of the statistics pass, once asked for
    /// ([`start_timing`](Self::start_timing)) on a device that has them.
    timer: Option<PassTimer>,
}

/// Two timestamps and the buffer they are resolved into, [`TIMER_BYTES`] long.
#[derive(Debug)]
struct PassTimer {
    queries: wgpu::QuerySet,
    resolved: wgpu::Buffer,
}

/// Bytes of the resolved timestamps: two u64 ticks, start and end.
pub(super) const TIMER_BYTES: u64 = 16;

/// The statistics pass's GPU time in ms from its resolved timestamps (`None` when the device
/// has none, or they are not in order).
pub(super) fn timer_ms(bytes: &[u8], period_ns: f32) -> Option<f64> {
    let tick = |at: usize| Some(u64::from_le_bytes(bytes.get(at..at + 8)?.try_into().ok()?));
    let (start, end) = (tick(0)?, tick(8)?);
    let ticks = end.checked_sub(start).filter(|_| start != 0)?;
    Some(ticks as f64 * f64::from(period_ns) * 1e-6)
}

/// Everything [`ColorStatsTargets::new`] binds.
pub(super) struct StatsInputs<'a> {
    pub uniforms: &'a wgpu::Buffer,
    /// Offset of the reduce params; the stats params follow 256 bytes later.
    pub params_offset: u64,
    pub render: &'a wgpu::TextureView,
    pub srgb_to_linear: &'a wgpu::Buffer,
    pub camera: CameraSource<'a>,
    /// The view's people's depth (their imposters), or a 1x1 stand-in.
    pub real_depth: &'a wgpu::TextureView,
    /// The render's objects, or a 1x1 stand-in.
    pub objects: &'a wgpu::TextureView,
}

/// Uniform bytes the params of [`ColorStatsTargets`] take from their offset on.
pub(super) const COLOR_PARAMS_BYTES: u64 = 512;

/// Bytes of each buffer of a user's [`ColorStatsTargets`] for frames of one size: what
/// [`ColorStatsTargets::new`] allocates (the timestamps of
/// [`start_timing`](ColorStatsTargets::start_timing) aside).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ColorLayout {
    partials: u64,
    object_partials: u64,
    transfer: u64,
}

impl ColorLayout {
    /// The buffers of statistics targets for `width` x `height` frames.
    pub fn of(width: u32, height: u32) -> Self {
        Self {
            partials: partials_bytes(width, height),
            object_partials: object_partials_bytes(width, height),
            transfer: TRANSFER_BYTES,
        }
    }

    /// Bytes of all of them.
    pub fn bytes(&self) -> u64 {
        self.partials + self.object_partials + self.transfer
    }
}

impl ColorStatsTargets {
    pub fn new(
        device: &wgpu::Device,
        pass: &ColorStatsPass,
        inputs: &StatsInputs<'_>,
        width: u32,
        height: u32,
    ) -> Self {
        let layout = ColorLayout::of(width, height);
        let partials = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("color partials"),
            size: layout.partials,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        // Each partial's moments of every object, for frames matched object by object.
        let object_partials = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("color object partials"),
            size: layout.object_partials,
            usage: wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        });
        let transfer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("color transfer"),
            size: layout.transfer,
            // Written by the reduce as storage; the composite reads it as a uniform.
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::UNIFORM
                | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let params = |offset: u64| {
            wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: inputs.uniforms,
                offset,
                size: NonZeroU64::new(PARAMS_BYTES),
            })
        };
        let bind = |layout, label, resources: Vec<wgpu::BindingResource<'_>>| {
            let entries: Vec<wgpu::BindGroupEntry<'_>> = resources
                .into_iter()
                .enumerate()
                .map(|(i, resource)| wgpu::BindGroupEntry {
                    binding: i as u32,
                    resource,
                })
                .collect();
            device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(label),
                layout,
                entries: &entries,
            })
        };
        let (stats_layout, camera_binding, pitch) = match inputs.camera {
            CameraSource::Buffer { buffer, pitch } => {
                (&pass.stats_layout, buffer.as_entire_binding(), pitch)
            }
            CameraSource::Texture(texture) => (
                &pass.stats_texture_layout,
                wgpu::BindingResource::TextureView(&texture.view),
                width,
            ),
        };
        let stats = bind(
            stats_layout,
            "color stats",
            vec![
                params(inputs.params_offset + 256),
                camera_binding,
                wgpu::BindingResource::TextureView(inputs.render),
                inputs.srgb_to_linear.as_entire_binding(),
                partials.as_entire_binding(),
                pass.surfaces.as_entire_binding(),
                wgpu::BindingResource::TextureView(inputs.real_depth),
                wgpu::BindingResource::TextureView(inputs.objects),
                object_partials.as_entire_binding(),
            ],
        );
        let reduce = bind(
            &pass.reduce_layout,
            "color reduce",
            vec![
                params(inputs.params_offset),
                partials.as_entire_binding(),
                transfer.as_entire_binding(),
                object_partials.as_entire_binding(),
            ],
        );
        Self {
            textured: matches!(inputs.camera, CameraSource::Texture(_)),
            pitch,
            stats,
            reduce,
            partials,
            object_partials,
            transfer,
            timer: None,
        }
    }

    /// Bytes of GPU memory these targets hold, measured from their buffers; the timestamps
    /// of [`start_timing`](Self::start_timing), for benchmarks only, are left out.
    pub fn gpu_bytes(&self) -> u64 {
        [&self.partials, &self.object_partials, &self.transfer]
            .map(wgpu::Buffer::size)
            .iter()
            .sum()
    }

    /// Times every later statistics pass with two timestamps, where the device has them
    /// (returns whether it does). Off unless asked, so that served frames do no diagnostic
    /// work.
    pub fn start_timing(&mut self, device: &wgpu::Device) -> bool {
        if device.features().contains(wgpu::Features::TIMESTAMP_QUERY) && self.timer.is_none() {
            self.timer = Some(PassTimer {
                queries: device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("color statistics timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count: 2,
                }),
                resolved: device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("color statistics timestamps"),
                    size: TIMER_BYTES,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
            });
        }
        self.timer.is_some()
    }

    /// Copies the pass's resolved timestamps ([`TIMER_BYTES`]) to `dst` at `offset`; returns
    /// whether there were any.
    pub fn copy_timer(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        dst: &wgpu::Buffer,
        offset: u64,
    ) -> bool {
        if let Some(timer) = &self.timer {
            encoder.copy_buffer_to_buffer(&timer.resolved, 0, dst, offset, TIMER_BYTES);
        }
        self.timer.is_some()
    }

    /// Writes the frame's params into `block`, which is copied to the uniforms at the params
    /// offset: `plan` reading this user's camera frame (its row pitch, set here).
    pub fn write_params(&self, block: &mut [u8], plan: &Plan, reduce: &ReduceParams) {
        let stats = plan.with_pitch(self.pitch).params;
        let reduce = bytemuck::bytes_of(reduce);
        let stats = bytemuck::bytes_of(&stats);
        block[..reduce.len()].copy_from_slice(reduce);
        block[256..256 + stats.len()].copy_from_slice(stats);
    }

    /// Records stage 1 and stage 2 in one compute pass (the camera buffer, or the camera
    /// texture, must already hold this frame).
    pub fn record(&self, pass: &ColorStatsPass, encoder: &mut wgpu::CommandEncoder, plan: &Plan) {
        let mut cpass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("color statistics"),
            timestamp_writes: self
                .timer
                .as_ref()
                .map(|t| wgpu::ComputePassTimestampWrites {
                    query_set: &t.queries,
                    beginning_of_pass_write_index: Some(0),
                    end_of_pass_write_index: Some(1),
                }),
        });
        // The stand-alone statistics (a texture) look for neither people nor phantoms.
        cpass.set_pipeline(match (self.textured, plan.objects(), plan.has_region()) {
            (true, _, _) => &pass.stats_texture,
            (false, true, _) => &pass.stats_objects,
            (false, false, true) if plan.through_lens() => &pass.stats_lens,
            (false, false, true) => &pass.stats_region,
            (false, false, false) => &pass.stats,
        });
        cpass.set_bind_group(0, &self.stats, &[]);
        cpass.dispatch_workgroups(plan.groups[0], plan.groups[1], 1);
        cpass.set_pipeline(&pass.reduce);
        cpass.set_bind_group(0, &self.reduce, &[]);
        cpass.dispatch_workgroups(1, 1, 1);
        drop(cpass);
        if let Some(timer) = &self.timer {
            encoder.resolve_query_set(&timer.queries, 0..2, &timer.resolved, 0);
        }
    }
}

impl Pass for ColorStatsPass {
    /// The view's statistics targets.
    type View<'v> = &'v ColorStatsTargets;

    /// Both statistics dispatches, when the view's plan runs a colour transfer.
    fn record(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        plan: &ViewPlan,
        view: &ColorStatsTargets,
    ) {
        if let Some(grid) = plan.transfer.statistics() {
            view.record(self, encoder, grid);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timestamps_become_milliseconds_only_when_in_order() {
        let ticks = |start: u64, end: u64| [start.to_le_bytes(), end.to_le_bytes()].concat();
        // Ticks of 1 ns: 2.5 ms between them.
        assert_eq!(timer_ms(&ticks(1_000, 2_501_000), 1.0), Some(2.5));
        assert_eq!(timer_ms(&ticks(10, 30), 50.0), Some(0.001));
        // Never written (zero), out of order, or cut short: no time.
        assert_eq!(timer_ms(&ticks(0, 2_000), 1.0), None);
        assert_eq!(timer_ms(&ticks(2_000, 1_000), 1.0), None);
        assert_eq!(timer_ms(&ticks(1, 2)[..12], 1.0), None);
    }
}
