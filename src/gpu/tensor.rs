//! Tensors: a GPU buffer (or a window of one) with a shape and an element type, plus upload/download.

use std::sync::{Arc, OnceLock};

use super::{Gpu, Stats};
use crate::error::{Error, Result};

/// Counts a buffer's bytes as live in its [`Gpu`]'s stats while any tensor on it exists.
#[derive(Debug)]
pub(crate) struct Lease {
    pub id: u64,
    pub stats: Arc<Stats>,
}

impl Drop for Lease {
    fn drop(&mut self) {
        self.stats.freed(self.id);
    }
}

/// Element type of a tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DType {
    F32,
    F16,
    U32,
    I32,
}

impl DType {
    pub fn size(self) -> usize {
        match self {
            DType::F16 => 2,
            _ => 4,
        }
    }
}

/// Host element types that map to a [`DType`].
pub trait Element: bytemuck::Pod {
    const DTYPE: DType;
}
impl Element for f32 {
    const DTYPE: DType = DType::F32;
}
impl Element for half::f16 {
    const DTYPE: DType = DType::F16;
}
impl Element for u32 {
    const DTYPE: DType = DType::U32;
}
impl Element for i32 {
    const DTYPE: DType = DType::I32;
}

/// The buffer a tensor's storage lives in, with the lease counting its bytes.
#[derive(Debug)]
pub(crate) struct Placed {
    pub buffer: Arc<wgpu::Buffer>,
    _lease: Arc<Lease>,
}

/// A pooled tensor's storage before [`super::ActivationPool::finish`] places it: a 16-byte
/// placeholder stands in for identity checks (`a.buffer() == b.buffer()`), and whatever needs the
/// real buffer first (a host write or read, a run, an indirect dispatch) gets a buffer of its own.
#[derive(Debug)]
pub(crate) struct Pending {
    placeholder: wgpu::Buffer,
    device: wgpu::Device,
    stats: Arc<Stats>,
    scope: String,
}

/// The storage behind a tensor and all its views: a buffer of `bytes`, placed now or (pooled) later.
#[derive(Debug)]
pub(crate) struct Storage {
    pub bytes: u64,
    pub shape: Vec<usize>,
    pub dtype: DType,
    pub placed: OnceLock<Placed>,
    pub pending: Option<Pending>,
}

impl Storage {
    /// The buffer, giving a still-pending storage a dedicated one.
    pub(crate) fn ensure_placed(&self) -> &Placed {
        self.placed.get_or_init(|| {
            let p = self.pending.as_ref().expect("storage without a buffer is pending");
            let buffer = p.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("tensor"),
                size: self.bytes,
                usage: USAGE,
                mapped_at_creation: false,
            });
            let id = p.stats.allocated_in(&p.scope, self.bytes, &self.shape, self.dtype);
            Placed { buffer: Arc::new(buffer), _lease: Arc::new(Lease { id, stats: p.stats.clone() }) }
        })
    }

    /// Whether this storage waits for a pool to place it.
    pub fn is_pending(&self) -> bool {
        self.pending.is_some() && self.placed.get().is_none()
    }

    /// Places a pending storage into `buffer` (shared with the other tenants of a pool slot).
    pub fn place(&self, buffer: Arc<wgpu::Buffer>, lease: Arc<Lease>) {
        let _ = self.placed.set(Placed { buffer, _lease: lease });
    }
}

/// A shaped, typed view of a GPU storage buffer. Cloning shares the buffer.
///
/// `offset` (in elements) lets a tensor be a window of a larger buffer, e.g. a channel range of a
/// concatenation that producers write into directly.
#[derive(Clone, Debug)]
pub struct Tensor {
    storage: Arc<Storage>,
    shape: Vec<usize>,
    dtype: DType,
    offset: usize,
    /// Kernels bind only these bytes `(start, size)` of the buffer (`offset` then counts from
    /// `start`): a window of a buffer larger than one binding, see [`Gpu::binding_window`].
    window: Option<(u64, u64)>,
}

pub(crate) const USAGE: wgpu::BufferUsages = wgpu::BufferUsages::STORAGE
    .union(wgpu::BufferUsages::COPY_SRC)
    .union(wgpu::BufferUsages::COPY_DST)
    .union(wgpu::BufferUsages::INDIRECT);

impl Tensor {
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }
    pub fn dtype(&self) -> DType {
        self.dtype
    }
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
    /// Offset of the first element within the buffer, in elements.
    pub fn offset(&self) -> usize {
        self.offset
    }
    /// The buffer (for a pooled tensor not yet placed: a placeholder that only identifies it).
    pub fn buffer(&self) -> &wgpu::Buffer {
        match (self.storage.placed.get(), &self.storage.pending) {
            (Some(p), _) => &p.buffer,
            (None, Some(p)) => &p.placeholder,
            (None, None) => unreachable!("a storage is placed or pending"),
        }
    }
    /// The real buffer: a pooled tensor not yet placed gets a buffer of its own.
    pub(crate) fn placed_buffer(&self) -> &wgpu::Buffer {
        &self.storage.ensure_placed().buffer
    }
    /// The shared handle of the buffer, e.g. for [`super::Grid::Indirect`] dispatches whose workgroup
    /// counts a kernel wrote into this tensor (a pooled tensor gets a buffer of its own).
    pub fn shared_buffer(&self) -> &Arc<wgpu::Buffer> {
        &self.storage.ensure_placed().buffer
    }
    pub(crate) fn storage(&self) -> &Arc<Storage> {
        &self.storage
    }
    /// The byte range kernels bind, `None` for the whole buffer.
    pub(crate) fn window(&self) -> Option<(u64, u64)> {
        self.window
    }
    /// Bytes this tensor covers.
    pub fn byte_len(&self) -> u64 {
        (self.numel() * self.dtype.size()) as u64
    }
    /// Elements the underlying buffer holds.
    pub fn capacity(&self) -> usize {
        self.storage.bytes as usize / self.dtype.size()
    }

    /// A window of `shape` starting `offset` elements after this tensor's start.
    pub fn view(&self, offset: usize, shape: &[usize]) -> Result<Tensor> {
        let n = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        let start = self.offset + offset;
        if n.and_then(|n| n.checked_add(offset)).is_none_or(|end| end > self.numel()) {
            return Err(Error::Invalid(format!(
                "view of {shape:?} at element {offset} does not fit in a tensor of shape {:?}",
                self.shape
            )));
        }
        Ok(Tensor { shape: shape.to_vec(), offset: start, ..self.clone() })
    }

    /// The element offset from the buffer's start (not from a binding window's).
    fn buffer_offset(&self) -> usize {
        self.offset + self.window.map_or(0, |(start, _)| start as usize / self.dtype.size())
    }

    /// The same elements under another shape with the same element count.
    pub fn reshape(&self, shape: &[usize]) -> Result<Tensor> {
        if shape.iter().product::<usize>() != self.numel() {
            return Err(Error::Invalid(format!("cannot reshape {:?} to {shape:?}", self.shape)));
        }
        Ok(Tensor { shape: shape.to_vec(), ..self.clone() })
    }
}

/// The bytes of a `shape` tensor of `dtype`, an error instead of a wrapped product (a size from a
/// config, a header or a flag can be anything).
fn shape_bytes(shape: &[usize], dtype: DType) -> Result<u64> {
    shape
        .iter()
        .try_fold(dtype.size() as u64, |n, &d| n.checked_mul(d as u64))
        .ok_or_else(|| Error::Invalid(format!("a tensor of shape {shape:?} ({dtype:?}) has more bytes than 2^64")))
}

impl Gpu {
    /// The buffer size for `bytes` of elements, checked against the binding limit.
    fn buffer_size(&self, bytes: u64, label: &str, large: bool) -> Result<u64> {
        let (max, name) = match large {
            false => (
                self.limits().max_storage_buffer_binding_size,
                "max_storage_buffer_binding_size (split or tile the work)",
            ),
            true => (self.limits().max_buffer_size, "max_buffer_size"),
        };
        if bytes > max {
            return Err(Error::Limit {
                op: "tensor allocation",
                msg: format!("{label}: {bytes} bytes"),
                name,
                limit: max,
            });
        }
        // Bindings may not be empty, and shaders may read any tensor as vec4s: round up to 16 bytes.
        Ok(bytes.max(16).div_ceil(16) * 16)
    }

    fn alloc(&self, bytes: u64, label: &str, usage: wgpu::BufferUsages, large: bool) -> Result<wgpu::Buffer> {
        let size = self.buffer_size(bytes, label, large)?;
        self.checked(
            || format!("allocating {label} ({bytes} bytes)"),
            || {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(label),
                    size,
                    usage,
                    mapped_at_creation: false,
                })
            },
        )
    }

    /// A zero-filled tensor. Inside an open [`super::ActivationPool`] it is an activation: its
    /// buffer may be shared with tensors whose uses in the frame do not overlap, so its contents
    /// before the frame writes it are undefined (not zeros).
    pub fn zeros(&self, shape: &[usize], dtype: DType) -> Result<Tensor> {
        if self.pool_is_open() {
            return self.pooled(shape, dtype, false);
        }
        self.zeros_with_usage(shape, dtype, USAGE)
    }

    /// [`Gpu::zeros`] that may exceed one storage binding (up to `max_buffer_size`): only for ops that
    /// bind it through windows of at most `max_storage_buffer_binding_size` ([`Gpu::binding_window`]);
    /// a kernel binding it whole fails when it is bound.
    pub fn zeros_large(&self, shape: &[usize], dtype: DType) -> Result<Tensor> {
        if self.pool_is_open() {
            return self.pooled(shape, dtype, true);
        }
        self.zeros_in(shape, dtype, USAGE, true)
    }

    /// What a binding window's start is rounded down to: `min_storage_buffer_offset_alignment`, at least 16 bytes.
    pub(crate) fn binding_alignment(&self) -> u64 {
        (self.limits().min_storage_buffer_offset_alignment as u64).max(16)
    }

    /// A window of `t` that a kernel may bind although `t`'s buffer exceeds one binding: the bytes
    /// from `t`'s start rounded down to `min_storage_buffer_offset_alignment` up to its end (rounded
    /// up to 16 bytes, within the buffer), its offset then counted from the window's start. An error
    /// when that exceeds `max_storage_buffer_binding_size`.
    pub fn binding_window(&self, t: &Tensor) -> Result<Tensor> {
        let size = t.dtype.size() as u64;
        let align = self.binding_alignment();
        let begin = t.buffer_offset() as u64 * size;
        let start = begin / align * align;
        let end = ((begin + t.byte_len()).max(start + 16).div_ceil(16) * 16).min(t.storage.bytes);
        let max = self.limits().max_storage_buffer_binding_size;
        if end - start > max {
            return Err(Error::Limit {
                op: "binding window",
                msg: format!("{:?} at element {}: {} bytes", t.shape, t.buffer_offset(), end - start),
                name: "max_storage_buffer_binding_size (split or tile the work)",
                limit: max,
            });
        }
        let offset = ((begin - start) / size) as usize;
        Ok(Tensor { offset, window: Some((start, end - start)), ..t.clone() })
    }

    /// A zero-filled tensor with a buffer of its own, also inside an [`super::ActivationPool`]: for
    /// storage the frame reads before (or without) writing it.
    pub fn zeros_dedicated(&self, shape: &[usize], dtype: DType) -> Result<Tensor> {
        self.zeros_with_usage(shape, dtype, USAGE)
    }

    pub(crate) fn zeros_with_usage(&self, shape: &[usize], dtype: DType, usage: wgpu::BufferUsages) -> Result<Tensor> {
        self.zeros_in(shape, dtype, usage, false)
    }

    fn zeros_in(&self, shape: &[usize], dtype: DType, usage: wgpu::BufferUsages, large: bool) -> Result<Tensor> {
        let buffer = self.alloc(shape_bytes(shape, dtype)?, "tensor", usage | USAGE, large)?;
        let id = self.stats.allocated(buffer.size(), shape, dtype);
        let lease = Arc::new(Lease { id, stats: self.stats.clone() });
        let storage = Storage {
            bytes: buffer.size(),
            shape: shape.to_vec(),
            dtype,
            placed: OnceLock::from(Placed { buffer: Arc::new(buffer), _lease: lease }),
            pending: None,
        };
        Ok(Tensor { storage: Arc::new(storage), shape: shape.to_vec(), dtype, offset: 0, window: None })
    }

    /// A pooled tensor, placed by [`super::ActivationPool::finish`].
    fn pooled(&self, shape: &[usize], dtype: DType, large: bool) -> Result<Tensor> {
        let bytes = self.buffer_size(shape_bytes(shape, dtype)?, "tensor", large)?;
        let placeholder = self.alloc(16, "pooled tensor placeholder", USAGE, false)?;
        let pending =
            Pending { placeholder, device: self.device.clone(), stats: self.stats.clone(), scope: self.scope_label() };
        let storage =
            Arc::new(Storage { bytes, shape: shape.to_vec(), dtype, placed: OnceLock::new(), pending: Some(pending) });
        self.register_pooled(&storage);
        Ok(Tensor { storage, shape: shape.to_vec(), dtype, offset: 0, window: None })
    }

    /// A new tensor holding `data` (row-major in `shape`); never pooled.
    pub fn upload<T: Element>(&self, data: &[T], shape: &[usize]) -> Result<Tensor> {
        let n = shape.iter().try_fold(1usize, |n, &d| n.checked_mul(d));
        if n != Some(data.len()) {
            return Err(Error::Invalid(format!("upload: {} values for shape {shape:?}", data.len())));
        }
        let t = self.zeros_dedicated(shape, T::DTYPE)?;
        let bytes = bytemuck::cast_slice::<T, u8>(data);
        if !bytes.len().is_multiple_of(4) {
            // An f16 tensor of odd length: queue writes move whole words, and a fresh buffer is rounded up
            // to 16 bytes, so its last word takes a zero half after the data.
            let mut padded = bytes.to_vec();
            padded.resize(bytes.len().next_multiple_of(4), 0);
            self.queue.write_buffer(t.placed_buffer(), 0, &padded);
            return Ok(t);
        }
        self.write(&t, data)?;
        Ok(t)
    }

    /// Overwrites `t` with `data`.
    pub fn write<T: Element>(&self, t: &Tensor, data: &[T]) -> Result<()> {
        if T::DTYPE != t.dtype || data.len() != t.numel() {
            return Err(Error::Invalid(format!(
                "write: {} {:?} values into a {:?} tensor of shape {:?}",
                data.len(),
                T::DTYPE,
                t.dtype,
                t.shape
            )));
        }
        let bytes = bytemuck::cast_slice::<T, u8>(data);
        let start = (t.buffer_offset() * t.dtype.size()) as u64;
        // Queue writes move whole 4-byte words; only f16 tensors can end mid-word.
        if !start.is_multiple_of(4) || !bytes.len().is_multiple_of(4) {
            return Err(Error::Invalid("write: f16 windows must start and end on 4-byte boundaries".into()));
        }
        if bytes.is_empty() {
            return Ok(());
        }
        self.queue.write_buffer(t.placed_buffer(), start, bytes);
        Ok(())
    }

    /// Copies `t` back to the host (waits for all submitted work).
    pub fn download<T: Element>(&self, t: &Tensor) -> Result<Vec<T>> {
        let Some(staging) = self.staging_for(t, T::DTYPE)? else { return Ok(Vec::new()) };
        self.download_via(t, &staging)
    }

    /// A staging buffer for downloads of `t` (`None` when `t` is empty).
    fn staging_for(&self, t: &Tensor, dtype: DType) -> Result<Option<wgpu::Buffer>> {
        if dtype != t.dtype {
            return Err(Error::Invalid(format!("download: tensor is {:?}, asked for {:?}", t.dtype, dtype)));
        }
        let start = (t.buffer_offset() * t.dtype.size()) as u64;
        let len = t.byte_len();
        if len == 0 {
            return Ok(None);
        }
        // Copies must start and end on 4-byte boundaries: widen, then trim.
        let (a, b) = (start / 4 * 4, (start + len).div_ceil(4) * 4);
        Ok(Some(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("download"),
            size: b - a,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })))
    }

    /// A download of `t` prepared once (its staging buffer made now): for a readback every frame
    /// that creates nothing.
    pub fn readback<T: Element>(&self, t: &Tensor) -> Result<Readback<T>> {
        let staging = self.staging_for(t, T::DTYPE)?;
        Ok(Readback { tensor: t.clone(), staging, busy: Default::default(), _element: std::marker::PhantomData })
    }

    /// Copies `t` through `staging` (made by [`Gpu::staging_for`] for it) and reads it.
    fn download_via<T: Element>(&self, t: &Tensor, staging: &wgpu::Buffer) -> Result<Vec<T>> {
        let start = (t.buffer_offset() * t.dtype.size()) as u64;
        let len = t.byte_len();
        let (a, b) = (start / 4 * 4, (start + len).div_ceil(4) * 4);
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(t.placed_buffer(), a, staging, 0, b - a);
        self.queue.submit([enc.finish()]);
        self.stats.submissions.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, .., move |r| {
            let _ = tx.send(r);
        });
        self.sync()?;
        rx.recv()
            .map_err(|e| Error::Gpu { context: "mapping a download".into(), message: e.to_string() })?
            .map_err(|e| Error::Gpu { context: "mapping a download".into(), message: e.to_string() })?;
        let view = staging
            .get_mapped_range(..)
            .map_err(|e| Error::Gpu { context: "reading a download".into(), message: e.to_string() })?;
        let skip = (start - a) as usize;
        let out = bytemuck::pod_collect_to_vec(&view[skip..skip + len as usize]);
        drop(view);
        staging.unmap();
        Ok(out)
    }
}

/// A prepared download ([`Gpu::readback`]).
#[derive(Debug)]
pub struct Readback<T> {
    tensor: Tensor,
    staging: Option<wgpu::Buffer>,
    /// One read at a time maps the staging buffer.
    busy: std::sync::Mutex<()>,
    _element: std::marker::PhantomData<T>,
}

impl<T: Element> Readback<T> {
    /// The tensor's values now (waits for all submitted work).
    pub fn read(&self, gpu: &Gpu) -> Result<Vec<T>> {
        let _busy = self.busy.lock().unwrap_or_else(|e| e.into_inner());
        match &self.staging {
            Some(staging) => gpu.download_via(&self.tensor, staging),
            None => Ok(Vec::new()),
        }
    }
}
