//! A wgpu device and queue, opened headless (no window, no surface): on the default adapter, or
//! on one of the adapters [`adapters`] lists, by its index there.
//!
//! The backend comes from `WGPU_BACKEND` (default Vulkan: lavapipe on CPU-only hosts, the
//! vendor driver elsewhere) and the default adapter from `WGPU_ADAPTER_NAME` when set. GPU errors that
//! escape an error scope are logged through `tracing`, never turned into a panic: one user's
//! bad frame must not take the device away from every other user.

use std::sync::{Arc, Mutex, PoisonError};

use super::GpuError;

/// The wgpu adapter, device and queue the renderer draws with.
#[derive(Debug)]
pub struct Gpu {
    adapter: wgpu::Adapter,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    /// Why the device was lost, once wgpu says it was.
    lost: Arc<Mutex<Option<String>>>,
}

/// A handle that can take the device away, as a driver reset or a removed GPU would: every
/// later use of it fails and [`Gpu::lost`] says why. For tests of what survives a loss.
#[derive(Debug, Clone)]
pub struct LossHandle(wgpu::Device);

impl LossHandle {
    pub fn lose(&self) {
        self.0.destroy();
    }
}

/// One adapter of the backend in use, as [`adapters`] lists it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AdapterSummary {
    /// Its place in the list: what [`Gpu::on_adapter`] opens.
    pub index: usize,
    pub name: String,
    pub backend: String,
    pub device_type: String,
    /// Whether it is a CPU implementation (lavapipe).
    pub on_cpu: bool,
}

/// The backends `WGPU_BACKEND` names, Vulkan where it names none.
fn backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN)
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    desc.backends = backends();
    wgpu::Instance::new(desc)
}

/// Every adapter of the backend in use, in wgpu's order: the indices [`Gpu::on_adapter`] takes.
pub fn adapters() -> Vec<AdapterSummary> {
    let found = pollster::block_on(instance().enumerate_adapters(backends()));
    found
        .iter()
        .enumerate()
        .map(|(index, adapter)| {
            let info = adapter.get_info();
            AdapterSummary {
                index,
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                on_cpu: info.device_type == wgpu::DeviceType::Cpu,
                name: info.name,
            }
        })
        .collect()
}

impl Gpu {
    /// Opens the default adapter and a device on it, blocking until both are ready.
    ///
    /// # Errors
    /// [`GpuError::NoAdapter`] when no adapter of the chosen backend exists,
    /// [`GpuError::RequestDevice`] when it cannot open a device.
    pub fn new_headless() -> Result<Gpu, GpuError> {
        pollster::block_on(async {
            let instance = instance();
            let adapter =
                wgpu::util::initialize_adapter_from_env_or_default(&instance, None).await?;
            Self::open(adapter).await
        })
    }

    /// Opens a device of its own on adapter `index` of [`adapters`]: opened twice, one adapter
    /// gives two devices.
    ///
    /// # Errors
    /// [`GpuError::NoSuchAdapter`] when there are not that many adapters,
    /// [`GpuError::RequestDevice`] when it cannot open a device.
    pub fn on_adapter(index: usize) -> Result<Gpu, GpuError> {
        pollster::block_on(async {
            let mut found = instance().enumerate_adapters(backends()).await;
            let count = found.len();
            if index >= count {
                return Err(GpuError::NoSuchAdapter { index, count });
            }
            Self::open(found.swap_remove(index)).await
        })
    }

    async fn open(adapter: wgpu::Adapter) -> Result<Gpu, GpuError> {
        let info = adapter.get_info();
        tracing::info!(
            adapter = %info.name,
            backend = ?info.backend,
            device_type = ?info.device_type,
            driver = %info.driver,
            driver_info = %info.driver_info,
            "GPU adapter selected"
        );
        // Everything the adapter offers: frame sizes up to 8192x8192 need storage bindings and
        // buffers past the WebGPU defaults (128 and 256 MiB). `FrameTargets` checks each size
        // against these limits, so an oversized frame is an error rather than a device loss.
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("mrdome"),
                // Timestamps, where the adapter has them, time the colour-statistics pass
                // (`TransferReport::statistics_gpu_ms`).
                required_features: adapter.features() & wgpu::Features::TIMESTAMP_QUERY,
                required_limits: adapter.limits(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await?;
        device.on_uncaptured_error(Arc::new(|err: wgpu::Error| {
            tracing::error!(cause = %err, "uncaptured GPU error");
        }));
        let lost = Arc::new(Mutex::new(None));
        let why = Arc::clone(&lost);
        device.set_device_lost_callback(move |reason, message| {
            tracing::error!(?reason, %message, "GPU device lost");
            let text = if message.is_empty() {
                format!("{reason:?}")
            } else {
                format!("{reason:?}: {message}")
            };
            *why.lock().unwrap_or_else(PoisonError::into_inner) = Some(text);
        });
        Ok(Gpu {
            adapter,
            device,
            queue,
            info,
            lost,
        })
    }

    /// Why the device was lost, once it has been: then nothing made on it works again, and a
    /// new [`Gpu`] must be opened and everything made again.
    pub fn lost(&self) -> Option<String> {
        self.lost
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// A handle that can take this device away.
    pub fn loss_handle(&self) -> LossHandle {
        LossHandle(self.device.clone())
    }

    /// Name, backend and type of the adapter in use.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// Whether the adapter is a CPU implementation (lavapipe): its work runs on the host's own
    /// cores, beside everything else the host does.
    pub fn runs_on_cpu(&self) -> bool {
        self.info.device_type == wgpu::DeviceType::Cpu
    }

    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }

    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
}
