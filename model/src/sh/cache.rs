//! The on-disk cache of precomputed transfer, keyed by a SHA-256 of the mesh's content and the
//! parameters, so a scene loads its transfer once per mesh and machine.
//!
//! Where: `$MRDOME_CACHE_DIR` if set, else `$XDG_CACHE_HOME/mrdome`, else `$HOME/.cache/mrdome`,
//! else the system temporary folder's `mrdome-cache`; files go in its `transfer/` folder, named
//! by the key in hex with `.prt`. Format version 1, little-endian:
//!
//! ```text
//! magic   8 bytes  "MRDPRT\r\n"  (the CR-LF catches text-mode mangling)
//! version u32      1
//! order   u32
//! samples u32      rays per vertex actually cast
//! count   u32      vertices
//! key     32 bytes the SHA-256 the file is named by
//! data    count * (order + 1)^2 f32, vertex-major
//! check   32 bytes SHA-256 of everything before it
//! ```
//!
//! A file that is short, long, of another version, for another key or with a bad checksum is
//! recomputed and replaced, never trusted; writes go to a temporary file renamed into place, so
//! a crash leaves either the old file or the new one. A cache that cannot be written is not an
//! error: the transfer is still returned, and the outcome says why it was not stored.

use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

use super::ShError;
use super::basis::coefficient_count;
use super::transfer::{Transfer, TransferMesh, TransferParams};

const MAGIC: &[u8; 8] = b"MRDPRT\r\n";
/// The cache format's version; bump it when the format or the estimator changes.
pub const FORMAT_VERSION: u32 = 1;
const HEADER: usize = 8 + 4 * 4 + 32;

/// What [`TransferCache::load_or_compute`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CacheOutcome {
    /// Read from the cache.
    Hit,
    /// Not cached yet: computed and stored.
    Stored,
    /// A cached file was unusable (the reason): computed again and replaced.
    Replaced(String),
    /// Computed, but the cache could not be written (the reason).
    NotStored(String),
}

/// A folder of cached transfer files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TransferCache {
    dir: PathBuf,
}

impl TransferCache {
    /// A cache in `dir` (created when first written).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The cache in [`default_dir`].
    pub fn from_env() -> Self {
        Self::new(default_dir())
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The file that holds the transfer of `mesh` with `params`.
    pub fn path_for(&self, mesh: &TransferMesh, params: &TransferParams) -> PathBuf {
        self.dir.join(format!("{}.prt", hex(&key(mesh, params))))
    }

    /// The cached transfer of `mesh` with `params`, or a fresh computation stored for next time.
    ///
    /// # Errors
    /// Only what [`Transfer::compute`] refuses; cache trouble is reported in the outcome.
    pub fn load_or_compute(
        &self,
        mesh: &TransferMesh,
        params: &TransferParams,
    ) -> Result<(Transfer, CacheOutcome), ShError> {
        let key = key(mesh, params);
        let path = self.dir.join(format!("{}.prt", hex(&key)));
        let replaced = match std::fs::read(&path) {
            Ok(bytes) => match decode(&bytes, &key, params, mesh.positions().len()) {
                Ok(transfer) => return Ok((transfer, CacheOutcome::Hit)),
                Err(reason) => Some(reason.to_string()),
            },
            Err(err) if err.kind() == std::io::ErrorKind::NotFound => None,
            Err(err) => Some(format!("cannot read {}: {err}", path.display())),
        };
        let transfer = Transfer::compute(mesh, params)?;
        let outcome = match self.store(&path, &encode(&transfer, &key)) {
            Err(err) => {
                let reason = format!("cannot write {}: {err}", path.display());
                tracing::warn!(cause = %reason, "transfer not cached");
                CacheOutcome::NotStored(reason)
            }
            Ok(()) => match replaced {
                Some(reason) => {
                    tracing::warn!(file = %path.display(), cause = %reason, "replaced an unusable transfer cache file");
                    CacheOutcome::Replaced(reason)
                }
                None => CacheOutcome::Stored,
            },
        };
        Ok((transfer, outcome))
    }

    fn store(&self, path: &Path, bytes: &[u8]) -> std::io::Result<()> {
        std::fs::create_dir_all(&self.dir)?;
        let tmp = path.with_extension(format!("prt.tmp{}", std::process::id()));
        std::fs::write(&tmp, bytes)?;
        std::fs::rename(&tmp, path).inspect_err(|_| {
            // The temporary file is useless now; a failure to remove it changes nothing.
            std::fs::remove_file(&tmp).ok();
        })
    }
}

/// `$MRDOME_CACHE_DIR`, else `$XDG_CACHE_HOME/mrdome`, else `$HOME/.cache/mrdome`, else the
/// temporary folder's `mrdome-cache`; with `transfer` appended.
pub fn default_dir() -> PathBuf {
    let non_empty = |name: &str| {
        std::env::var_os(name)
            .filter(|v| !v.is_empty())
            .map(PathBuf::from)
    };
    let base = non_empty("MRDOME_CACHE_DIR")
        .or_else(|| non_empty("XDG_CACHE_HOME").map(|d| d.join("mrdome")))
        .or_else(|| non_empty("HOME").map(|d| d.join(".cache").join("mrdome")))
        .unwrap_or_else(|| std::env::temp_dir().join("mrdome-cache"));
    base.join("transfer")
}

/// SHA-256 of the format version, the parameters and the mesh's content.
pub fn key(mesh: &TransferMesh, params: &TransferParams) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(b"mrdome transfer");
    h.update(FORMAT_VERSION.to_le_bytes());
    h.update((params.order as u64).to_le_bytes());
    h.update(params.sample_count().to_le_bytes());
    h.update(params.seed.to_le_bytes());
    h.update((mesh.positions().len() as u64).to_le_bytes());
    for v in mesh.positions().iter().chain(mesh.normals()).flatten() {
        h.update(v.to_le_bytes());
    }
    h.update((mesh.indices().len() as u64).to_le_bytes());
    for i in mesh.indices() {
        h.update(i.to_le_bytes());
    }
    h.finalize().into()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn encode(t: &Transfer, key: &[u8; 32]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER + 4 * t.coefficients.len() + 32);
    out.extend_from_slice(MAGIC);
    for v in [FORMAT_VERSION, t.order as u32, t.samples, t.len() as u32] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out.extend_from_slice(key);
    for c in &t.coefficients {
        out.extend_from_slice(&c.to_le_bytes());
    }
    let check: [u8; 32] = Sha256::digest(&out).into();
    out.extend_from_slice(&check);
    out
}

/// Why a cached transfer file cannot be used (it is computed again and replaced).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
enum CacheFileError {
    #[error("not a transfer cache file")]
    NotACacheFile,
    #[error("format version {0}, expected {FORMAT_VERSION}")]
    Version(u32),
    #[error("made for another mesh or other parameters")]
    OtherMesh,
    #[error("{actual} bytes, expected {expected}")]
    Length { actual: usize, expected: usize },
    #[error("checksum mismatch")]
    Checksum,
}

fn decode(
    bytes: &[u8],
    key: &[u8; 32],
    params: &TransferParams,
    vertices: usize,
) -> Result<Transfer, CacheFileError> {
    if bytes.len() < HEADER + 32 || &bytes[..8] != MAGIC {
        return Err(CacheFileError::NotACacheFile);
    }
    let word = |i: usize| {
        let at = 8 + 4 * i;
        u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
    };
    let (version, order, samples, count) = (word(0), word(1), word(2), word(3));
    if version != FORMAT_VERSION {
        return Err(CacheFileError::Version(version));
    }
    if &bytes[24..56] != key
        || order as usize != params.order
        || samples != params.sample_count()
        || count as usize != vertices
    {
        return Err(CacheFileError::OtherMesh);
    }
    let floats = vertices * coefficient_count(params.order);
    if bytes.len() != HEADER + 4 * floats + 32 {
        return Err(CacheFileError::Length {
            actual: bytes.len(),
            expected: HEADER + 4 * floats + 32,
        });
    }
    let (body, check) = bytes.split_at(bytes.len() - 32);
    if Sha256::digest(body).as_slice() != check {
        return Err(CacheFileError::Checksum);
    }
    let coefficients = body[HEADER..]
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(Transfer {
        order: params.order,
        samples,
        coefficients,
    })
}
