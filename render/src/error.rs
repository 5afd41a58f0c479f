//! Why the GPU, the renderer, a frame's targets or one frame failed, and the error scopes that
//! turn wgpu's validation and out-of-memory errors into returned errors.

use mrdome_protocol::PoseError;

/// Why the GPU, the renderer or a frame's targets could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no suitable GPU adapter: {0}")]
    NoAdapter(#[from] wgpu::RequestAdapterError),
    #[error("there is no GPU adapter {index}: the backend has {count}")]
    NoSuchAdapter { index: usize, count: usize },
    #[error("the GPU adapter refused to open a device: {0}")]
    RequestDevice(#[from] wgpu::RequestDeviceError),
    #[error("a {width}x{height} frame is not supported by this GPU: {reason}")]
    FrameSize {
        width: u32,
        height: u32,
        reason: String,
    },
    #[error("the scene does not fit the GPU's index ranges: {0}")]
    SceneTooLarge(String),
    #[error("GPU error while {context}: {source}")]
    Wgpu {
        context: &'static str,
        #[source]
        source: wgpu::Error,
    },
    #[error("cannot light the scene's fire: {0}")]
    Fire(String),
}

/// Why one frame could not be rendered. None of these leave the renderer unusable: the next
/// frame with valid inputs renders normally.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("camera frame has {actual} bytes; a {width}x{height} RGBA8 frame has {expected}")]
    CameraFrameSize {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("invalid pose: {0}")]
    Pose(#[from] PoseError),
    #[error(
        "a fisheye pose ({lens:?}) is drawn through cube faces of its own, one camera at a \
         time; a view of several cameras takes pinhole poses only"
    )]
    Lens { lens: mrdome_protocol::Lens },
    #[error("cannot make the targets this frame needs: {0}")]
    Targets(#[from] GpuError),
    #[error("GPU error while rendering: {0}")]
    Wgpu(#[from] wgpu::Error),
    #[error("waiting for the GPU failed: {0}")]
    Poll(#[from] wgpu::PollError),
    #[error("mapping a staging buffer failed: {0}")]
    Map(#[from] wgpu::BufferAsyncError),
    #[error("reading a mapped staging buffer failed: {0}")]
    MappedRange(#[from] wgpu::MapRangeError),
    #[error("the GPU did not finish mapping a staging buffer")]
    MapIncomplete,
    #[error("render has {actual} pixels; a {width}x{height} frame has {expected}")]
    RenderSize {
        width: u32,
        height: u32,
        expected: usize,
        actual: usize,
    },
    #[error("render pixel {index} has a value that is not a finite number within +-65504 (f16)")]
    NonFiniteRender { index: usize },
    #[error("these targets have no texture for a caller's render")]
    NoRenderTarget,
    #[error("cannot take this environment light: {0}")]
    Environment(String),
    #[error(
        "a view takes 1 to 6 cameras, each with its targets and output; got {cameras} cameras, \
         {targets} targets, {outputs} outputs"
    )]
    View {
        cameras: usize,
        targets: usize,
        outputs: usize,
    },
}

/// Error scopes around a block of GPU calls, so a validation or out-of-memory error becomes a
/// returned error instead of a log line (or, without a handler, a panic).
///
/// Fields drop in declaration order, which is the reverse of the order they are pushed in: a
/// scope left by an early return then pops in the order wgpu requires instead of panicking.
pub(crate) struct ErrorScopes {
    validation: wgpu::ErrorScopeGuard,
    out_of_memory: wgpu::ErrorScopeGuard,
}

impl ErrorScopes {
    pub(crate) fn push(device: &wgpu::Device) -> Self {
        let out_of_memory = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
        Self {
            validation,
            out_of_memory,
        }
    }

    /// Pops both scopes (innermost first) and returns the first error either caught. On
    /// wgpu-core backends the errors are known synchronously, so this does not wait on the GPU.
    pub(crate) fn pop(self) -> Result<(), wgpu::Error> {
        let validation = pollster::block_on(self.validation.pop());
        let out_of_memory = pollster::block_on(self.out_of_memory.pop());
        validation.or(out_of_memory).map_or(Ok(()), Err)
    }
}
