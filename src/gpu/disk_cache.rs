//! The driver's compiled pipelines, kept on disk between processes (wgpu's pipeline cache, Vulkan only).
//!
//! The file lives in a per-user cache folder (see [`PipelineCacheSetting`]) and is named by the
//! adapter (vendor and device ids, a hash of the adapter name, driver name and version, backend
//! and engine version). Inside, a header repeats that full key and carries the data's length and
//! checksum: a file that is truncated, corrupt or written for another adapter, driver or engine
//! is ignored (and replaced at the next save), never handed to the driver. wgpu checks its own
//! header inside the data as well.

use std::hash::Hasher;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Overrides the cache folder; `off` (or `0`, `false`, empty) disables the pipeline cache.
pub const CACHE_DIR_ENV: &str = "BEVDILATION_CACHE_DIR";

const MAGIC: &[u8; 8] = b"BEVDPC01";

/// Where compiled pipelines are kept between processes.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub enum PipelineCacheSetting {
    /// [`CACHE_DIR_ENV`] when set, else `$XDG_CACHE_HOME/bevdilation`, else `~/.cache/bevdilation`.
    #[default]
    FromEnv,
    /// Compile every process from scratch (the driver's own caches still apply).
    Off,
    /// This folder.
    Dir(PathBuf),
}

impl PipelineCacheSetting {
    /// The folder this setting names, or `None` when disabled (or no home folder is known).
    pub fn folder(&self) -> Option<PathBuf> {
        match self {
            PipelineCacheSetting::Off => None,
            PipelineCacheSetting::Dir(d) => Some(d.clone()),
            PipelineCacheSetting::FromEnv => match std::env::var_os(CACHE_DIR_ENV) {
                Some(v) => {
                    let s = v.to_string_lossy();
                    if ["", "off", "0", "false", "none"].contains(&s.to_ascii_lowercase().as_str()) {
                        None
                    } else {
                        Some(PathBuf::from(v))
                    }
                }
                None => default_folder(),
            },
        }
    }
}

/// The per-user cache folder shared by the engine's caches.
fn default_folder() -> Option<PathBuf> {
    let xdg = std::env::var_os("XDG_CACHE_HOME").filter(|v| !v.is_empty()).map(PathBuf::from);
    let base = xdg.or_else(|| std::env::var_os("HOME").filter(|v| !v.is_empty()).map(|h| Path::new(&h).join(".cache")));
    base.map(|b| b.join("bevdilation"))
}

/// The full key of the adapter's cache: everything that makes compiled pipelines invalid.
pub(crate) fn adapter_key(info: &wgpu::AdapterInfo) -> String {
    format!(
        "engine {} | wgpu 30 | {:?} | vendor {:#x} device {:#x} | {} | driver {} {}",
        env!("CARGO_PKG_VERSION"),
        info.backend,
        info.vendor,
        info.device,
        info.name,
        info.driver,
        info.driver_info
    )
}

fn fnv64(bytes: &[u8]) -> u64 {
    // FNV-1a: a stable checksum (std's DefaultHasher may change between Rust releases).
    let mut h = Fnv(0xcbf2_9ce4_8422_2325);
    h.write(bytes);
    h.finish()
}

struct Fnv(u64);
impl Hasher for Fnv {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
    }
}

/// The cache file for an adapter in `folder`.
pub(crate) fn file_for(folder: &Path, info: &wgpu::AdapterInfo) -> PathBuf {
    let key = adapter_key(info);
    folder.join(format!("pipelines-{:04x}-{:04x}-{:016x}.bin", info.vendor, info.device, fnv64(key.as_bytes())))
}

/// The header + data written to disk.
pub(crate) fn encode(key: &str, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + key.len() + 32);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(key.len() as u32).to_le_bytes());
    out.extend_from_slice(key.as_bytes());
    out.extend_from_slice(&(data.len() as u64).to_le_bytes());
    out.extend_from_slice(&fnv64(data).to_le_bytes());
    out.extend_from_slice(data);
    out
}

/// The data of a file written by [`encode`] for `key`, or why it is not usable.
pub(crate) fn decode<'a>(key: &str, file: &'a [u8]) -> std::result::Result<&'a [u8], &'static str> {
    let rest = file.strip_prefix(MAGIC.as_slice()).ok_or("not a bevdilation pipeline cache")?;
    let (len, rest) = rest.split_at_checked(4).ok_or("truncated header")?;
    let key_len = u32::from_le_bytes(len.try_into().unwrap()) as usize;
    let (stored_key, rest) = rest.split_at_checked(key_len).ok_or("truncated header")?;
    if stored_key != key.as_bytes() {
        return Err("written for another adapter, driver or engine version");
    }
    let (len, rest) = rest.split_at_checked(8).ok_or("truncated header")?;
    let (sum, data) = rest.split_at_checked(8).ok_or("truncated header")?;
    if u64::from_le_bytes(len.try_into().unwrap()) != data.len() as u64 {
        return Err("truncated or extended data");
    }
    if u64::from_le_bytes(sum.try_into().unwrap()) != fnv64(data) {
        return Err("corrupt data (checksum)");
    }
    Ok(data)
}

/// A wgpu pipeline cache and the file it was read from and is saved to.
pub(crate) struct DiskCache {
    pub cache: wgpu::PipelineCache,
    pub path: PathBuf,
    key: String,
    /// Bytes of driver data read from the file (0: started empty).
    pub loaded_bytes: usize,
    /// Why the file was not used, when it existed and was not.
    pub rejected: Option<String>,
}

impl DiskCache {
    /// Opens the cache for the device in `folder`: the file's data when it is valid for this
    /// adapter, else an empty cache.
    pub fn open(device: &wgpu::Device, info: &wgpu::AdapterInfo, folder: &Path) -> DiskCache {
        let path = file_for(folder, info);
        let key = adapter_key(info);
        let bytes = std::fs::read(&path).ok();
        let (data, rejected) = match bytes.as_deref().map(|b| decode(&key, b)) {
            None => (None, None),
            Some(Ok(d)) => (Some(d), None),
            Some(Err(why)) => (None, Some(why.to_string())),
        };
        // SAFETY: `data` is what `PipelineCache::get_data` returned for an adapter with this
        // exact key (checked above, with the checksum); wgpu validates its own header again and,
        // with `fallback`, starts empty when the driver refuses it.
        let cache = unsafe {
            device.create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                label: Some("bevdilation pipelines"),
                data,
                fallback: true,
            })
        };
        DiskCache { cache, path, key, loaded_bytes: data.map_or(0, <[u8]>::len), rejected }
    }

    /// Writes the driver's current cache data to the file; returns its size (`None`: the driver has none).
    pub fn save(&self) -> Result<Option<usize>> {
        match self.cache.get_data() {
            None => Ok(None),
            Some(data) => {
                let dir = self.path.parent().unwrap_or(Path::new("."));
                std::fs::create_dir_all(dir)
                    .map_err(|e| Error::Invalid(format!("creating the cache folder {}: {e}", dir.display())))?;
                crate::files::write_bytes(&self.path, &encode(&self.key, &data))?;
                Ok(Some(data.len()))
            }
        }
    }
}
