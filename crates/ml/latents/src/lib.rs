//! The latent cache: a data set encoded once, one memory-mappable file per episode; the
//! [`EncoderIdentity`] that says which encoder made it, and the FNV-1a content hash
//! ([`fnv1a`]) that identities and model hashes are made of.
//!
//! A crate of its own, with no recording formats (MCAP, PNG) in its dependencies, so that the
//! world model reads latents without linking the episode reader; `wmwatch_dataset` re-exports
//! it as `wmwatch_dataset::latent_cache`.
//!
//! ```text
//! CACHE/cache.json                  which data set and which encoder (identity, shapes)
//! CACHE/<episode id>.latents        one file per episode
//! ```
//!
//! Episode file layout (little-endian):
//!
//! ```text
//! offset  size      content
//! 0       8         magic "WMWLATC1"
//! 8       8         u64 header length n
//! 16      n         header, JSON (CacheHeader)
//! ..      to 64     zero padding; data starts at a multiple of 64
//! data    4*S*L     latents, f32: S steps x [V views x C channels x h x w]
//! ..      4*S*P     states, f32: S x P
//! ..      4*S*A     actions, f32: S x A
//! ```
//!
//! The file length must be exactly what the header implies. A cache whose encoder identity or
//! shapes differ from what a caller expects is refused ([`CacheError::EncoderMismatch`]).

use std::borrow::Cow;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// File magic.
pub const MAGIC: &[u8; 8] = b"WMWLATC1";
/// File name of the cache's index.
pub const INDEX_FILE: &str = "cache.json";

/// What encoder produced the latents: enough to refuse a cache made with another.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderIdentity {
    /// Name, e.g. `bundled-dct8-128` or a Cosmos export's file name.
    pub name: String,
    /// Hash of the model file's bytes (hex).
    pub hash: String,
    /// Input height and width.
    pub input: [u32; 2],
    /// Latent channels, height and width.
    pub latent: [u32; 3],
}

/// `name (hash; HxW -> CxHxW)`: what an error shows of an encoder.
impl std::fmt::Display for EncoderIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ([ih, iw], [c, h, w]) = (self.input, self.latent);
        write!(f, "{} ({}; {ih}x{iw} -> {c}x{h}x{w})", self.name, self.hash)
    }
}

/// The header of one episode's cache file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CacheHeader {
    /// Format version, 1.
    pub format_version: u32,
    /// Episode id.
    pub episode_id: String,
    /// The encoder.
    pub encoder: EncoderIdentity,
    /// Views V.
    pub views: u32,
    /// Steps S.
    pub steps: u64,
    /// State dimension P.
    pub state_dim: u32,
    /// Action dimension A.
    pub action_dim: u32,
    /// Frames per second of the episode.
    pub fps: f64,
}

impl CacheHeader {
    /// Floats of one step's latents.
    pub fn latent_len(&self) -> usize {
        let [c, h, w] = self.encoder.latent;
        self.views as usize * c as usize * h as usize * w as usize
    }

    fn data_bytes(&self) -> u64 {
        4 * self.steps * (self.latent_len() as u64 + u64::from(self.state_dim) + u64::from(self.action_dim))
    }
}

/// The cache's index file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CacheIndex {
    /// Format version, 1.
    pub format_version: u32,
    /// The data set folder it was built from.
    pub dataset: String,
    /// Hash of the data set's manifest (hex), to notice a data set that changed since.
    pub manifest_hash: String,
    /// The encoder.
    pub encoder: EncoderIdentity,
    /// Episode ids cached, sorted.
    pub episodes: Vec<String>,
}

/// Problems with a cache.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CacheError {
    /// A file could not be read or written.
    #[error("{}: {source}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// Not a cache file, or a corrupt header.
    #[error("{}: not a wmwatch latent cache file ({what})", file.display())]
    Format {
        /// The file.
        file: PathBuf,
        /// What is wrong.
        what: &'static str,
    },
    /// The header's JSON does not parse.
    #[error("{}: bad cache header: {source}", file.display())]
    Header {
        /// The file.
        file: PathBuf,
        /// The cause.
        source: serde_json::Error,
    },
    /// The file is shorter or longer than its header implies.
    #[error("{}: {found} data bytes, the header implies {expected}", file.display())]
    Length {
        /// The file.
        file: PathBuf,
        /// Bytes implied.
        expected: u64,
        /// Bytes present.
        found: u64,
    },
    /// The cache was built with another encoder (or other shapes) than expected. Both are
    /// named, so that a user knows which `wmwatch encode --encoder` the caller needs.
    #[error(
        "{}: latents of encoder {found}, but {expected} is needed; encode the data set with it into a cache of its own (wmwatch encode --encoder)",
        file.display()
    )]
    EncoderMismatch {
        /// The file.
        file: PathBuf,
        /// Expected identity.
        expected: Box<EncoderIdentity>,
        /// Identity found.
        found: Box<EncoderIdentity>,
    },
    /// The data given to the writer does not match the header.
    #[error("{}: {field} has {found} floats, the header implies {expected}", file.display())]
    Shape {
        /// The file.
        file: PathBuf,
        /// `latents`, `states` or `actions`.
        field: &'static str,
        /// Implied.
        expected: usize,
        /// Given.
        found: usize,
    },
}

/// Writes one episode's cache file (atomically, through `path.tmp`).
pub fn write_episode(
    path: &Path,
    header: &CacheHeader,
    latents: &[f32],
    states: &[f32],
    actions: &[f32],
) -> Result<(), CacheError> {
    let s = header.steps as usize;
    for (field, expected, found) in [
        ("latents", s * header.latent_len(), latents.len()),
        ("states", s * header.state_dim as usize, states.len()),
        ("actions", s * header.action_dim as usize, actions.len()),
    ] {
        if expected != found {
            return Err(CacheError::Shape { file: path.to_path_buf(), field, expected, found });
        }
    }
    let json = serde_json::to_vec(header).expect("a header serialises");
    let mut out = Vec::with_capacity(64 + json.len() + header.data_bytes() as usize);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&(json.len() as u64).to_le_bytes());
    out.extend_from_slice(&json);
    out.resize(out.len().next_multiple_of(64), 0);
    for v in latents.iter().chain(states).chain(actions) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let tmp = path.with_extension("latents.tmp");
    std::fs::write(&tmp, &out).map_err(|source| CacheError::Io { file: tmp.clone(), source })?;
    std::fs::rename(&tmp, path).map_err(|source| CacheError::Io { file: path.to_path_buf(), source })
}

/// One episode's cache, memory-mapped.
#[derive(Debug)]
pub struct EpisodeLatents {
    header: CacheHeader,
    map: memmap2::Mmap,
    data_start: usize,
    /// The data as floats where the map's data is not f32-aligned (never seen: a map is
    /// page-aligned and the data starts at a multiple of 64); `None`: read in place.
    copy: Option<Vec<f32>>,
}

/// Little-endian `bytes` (a multiple of 4 long) as f32: in place where they are f32-aligned,
/// else copied.
fn le_f32s(bytes: &[u8]) -> Cow<'_, [f32]> {
    // Little-endian on disk; this build targets little-endian machines only.
    const { assert!(cfg!(target_endian = "little")) };
    match bytemuck::try_cast_slice(bytes) {
        Ok(floats) => Cow::Borrowed(floats),
        Err(_) => {
            Cow::Owned(bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().expect("4 bytes"))).collect())
        }
    }
}

impl EpisodeLatents {
    /// Maps `path` and checks magic, header and length.
    pub fn open(path: &Path) -> Result<Self, CacheError> {
        let file = File::open(path).map_err(|source| CacheError::Io { file: path.to_path_buf(), source })?;
        // SAFETY: the map is read-only; cache files are written once, atomically, by rename,
        // so no other process writes into a file while it is mapped.
        let map = unsafe { memmap2::Mmap::map(&file) }
            .map_err(|source| CacheError::Io { file: path.to_path_buf(), source })?;
        let fmt = |what| CacheError::Format { file: path.to_path_buf(), what };
        if map.len() < 16 || &map[..8] != MAGIC {
            return Err(fmt("bad magic"));
        }
        let n = u64::from_le_bytes(map[8..16].try_into().expect("8 bytes")) as usize;
        if n > map.len() - 16 {
            return Err(fmt("header length beyond the file"));
        }
        let header: CacheHeader = serde_json::from_slice(&map[16..16 + n])
            .map_err(|source| CacheError::Header { file: path.to_path_buf(), source })?;
        if header.format_version != 1 {
            return Err(fmt("unsupported format version"));
        }
        let data_start = (16 + n).next_multiple_of(64);
        let found = (map.len() as u64).saturating_sub(data_start as u64);
        if found != header.data_bytes() {
            return Err(CacheError::Length { file: path.to_path_buf(), expected: header.data_bytes(), found });
        }
        let copy = match le_f32s(&map[data_start..]) {
            Cow::Borrowed(_) => None,
            Cow::Owned(floats) => Some(floats),
        };
        Ok(Self { header, map, data_start, copy })
    }

    /// The header.
    pub fn header(&self) -> &CacheHeader {
        &self.header
    }

    /// Steps.
    pub fn steps(&self) -> usize {
        self.header.steps as usize
    }

    fn floats(&self, offset_floats: usize, len: usize) -> &[f32] {
        let all: &[f32] = match &self.copy {
            Some(floats) => floats,
            // `open` found the data aligned (else `copy` is set), so the cast cannot fail.
            None => bytemuck::cast_slice(&self.map[self.data_start..]),
        };
        &all[offset_floats..offset_floats + len]
    }

    /// Step `t`'s latents, `[V, C, h, w]` flattened.
    pub fn latents(&self, t: usize) -> &[f32] {
        let l = self.header.latent_len();
        self.floats(t * l, l)
    }

    /// Step `t`'s state.
    pub fn state(&self, t: usize) -> &[f32] {
        let (s, p) = (self.steps(), self.header.state_dim as usize);
        self.floats(s * self.header.latent_len() + t * p, p)
    }

    /// Step `t`'s action.
    pub fn action(&self, t: usize) -> &[f32] {
        let (s, p, a) = (self.steps(), self.header.state_dim as usize, self.header.action_dim as usize);
        self.floats(s * (self.header.latent_len() + p) + t * a, a)
    }
}

/// FNV-1a 64 of bytes, as hex: a stable content hash for identities.
pub fn fnv1a_hex(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes))
}

/// FNV-1a 64 of `bytes`, as a number (what [`fnv1a_hex`] writes in hex): the `fnv` crate's, as
/// the encoder's content hash (`wmwatch_encoder::fnv1a64`), so a cache's encoder hash and a
/// latent header's are the same number.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    use std::hash::Hasher;
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    h.finish()
}

/// Continues an FNV-1a 64 hash `h` over more bytes: `fnv1a_extend(fnv1a(a), b)` is the hash of
/// `a` followed by `b`.
pub fn fnv1a_extend(h: u64, bytes: &[u8]) -> u64 {
    use std::hash::Hasher;
    let mut hasher = fnv::FnvHasher::with_key(h);
    hasher.write(bytes);
    hasher.finish()
}

/// A cache folder.
#[derive(Debug, Clone)]
pub struct LatentCache {
    dir: PathBuf,
    /// Its index.
    pub index: CacheIndex,
}

impl LatentCache {
    /// Opens `dir/cache.json`; refuses a cache built with another encoder than `expected` (if given).
    pub fn open(dir: &Path, expected: Option<&EncoderIdentity>) -> Result<Self, CacheError> {
        let file = dir.join(INDEX_FILE);
        let text = std::fs::read(&file).map_err(|source| CacheError::Io { file: file.clone(), source })?;
        let index: CacheIndex =
            serde_json::from_slice(&text).map_err(|source| CacheError::Header { file: file.clone(), source })?;
        if let Some(want) = expected.filter(|w| **w != index.encoder) {
            return Err(CacheError::EncoderMismatch {
                file,
                expected: Box::new(want.clone()),
                found: Box::new(index.encoder),
            });
        }
        Ok(Self { dir: dir.to_path_buf(), index })
    }

    /// Path of an episode's file in a cache folder.
    pub fn episode_path(dir: &Path, episode_id: &str) -> PathBuf {
        dir.join(format!("{episode_id}.latents"))
    }

    /// Maps one episode, checking it was made by this cache's encoder.
    pub fn episode(&self, episode_id: &str) -> Result<EpisodeLatents, CacheError> {
        let path = Self::episode_path(&self.dir, episode_id);
        let e = EpisodeLatents::open(&path)?;
        if e.header.encoder != self.index.encoder {
            return Err(CacheError::EncoderMismatch {
                file: path,
                expected: Box::new(self.index.encoder.clone()),
                found: Box::new(e.header.encoder.clone()),
            });
        }
        Ok(e)
    }

    /// Writes the index file.
    pub fn write_index(dir: &Path, index: &CacheIndex) -> Result<(), CacheError> {
        let file = dir.join(INDEX_FILE);
        let text = serde_json::to_vec_pretty(index).expect("an index serialises");
        std::fs::write(&file, text).map_err(|source| CacheError::Io { file, source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        // FNV-1a 64 (draft-eastlake-fnv): "", "a", "foobar".
        assert_eq!(fnv1a(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x8594_4171_f739_67e8);
        assert_eq!(fnv1a_extend(fnv1a(b"foo"), b"bar"), fnv1a(b"foobar"));
        assert_eq!(fnv1a_hex(b"a"), "af63dc4c8601ec8c");
    }

    #[test]
    fn an_encoder_mismatch_names_the_caches_encoder_and_the_one_needed_in_words() {
        let dir = tempfile::tempdir().unwrap();
        let bundled = EncoderIdentity {
            name: "bundled-dct8-128.onnx".into(),
            hash: "a9b985194bf55143".into(),
            input: [128, 128],
            latent: [16, 16, 16],
        };
        let mobilenet = EncoderIdentity {
            name: "mobilenetv2-s8-128.onnx".into(),
            hash: "8692a863ae167578".into(),
            input: [128, 128],
            latent: [32, 16, 16],
        };
        let index = CacheIndex {
            format_version: 1,
            dataset: "d".into(),
            manifest_hash: fnv1a_hex(b"m"),
            encoder: bundled,
            episodes: vec![],
        };
        LatentCache::write_index(dir.path(), &index).unwrap();
        let e = LatentCache::open(dir.path(), Some(&mobilenet)).unwrap_err().to_string();
        let file = dir.path().join(INDEX_FILE);
        assert_eq!(
            e,
            format!(
                "{}: latents of encoder bundled-dct8-128.onnx (a9b985194bf55143; 128x128 -> 16x16x16), \
                 but mobilenetv2-s8-128.onnx (8692a863ae167578; 128x128 -> 32x16x16) is needed; \
                 encode the data set with it into a cache of its own (wmwatch encode --encoder)",
                file.display()
            )
        );
    }

    fn header(steps: u64) -> CacheHeader {
        CacheHeader {
            format_version: 1,
            episode_id: "ep".into(),
            encoder: EncoderIdentity {
                name: "test".into(),
                hash: fnv1a_hex(b"x"),
                input: [16, 16],
                latent: [16, 2, 2],
            },
            views: 1,
            steps,
            state_dim: 2,
            action_dim: 3,
            fps: 10.0,
        }
    }

    #[test]
    fn write_map_and_read_back() {
        // Removed when the test ends.
        let scratch_dir = tempfile::Builder::new().prefix("wmwatch-cache-").tempdir().unwrap();
        let dir = scratch_dir.path().to_path_buf();
        let p = dir.join("ep.latents");
        let h = header(3);
        let lat: Vec<f32> = (0..3 * 64).map(|i| i as f32 * 0.5).collect();
        let st: Vec<f32> = (0..6).map(|i| -(i as f32)).collect();
        let ac: Vec<f32> = (0..9).map(|i| 100.0 + i as f32).collect();
        write_episode(&p, &h, &lat, &st, &ac).unwrap();
        let e = EpisodeLatents::open(&p).unwrap();
        assert_eq!(e.latents(2)[0], 64.0);
        assert_eq!(e.latents(1), &lat[64..128]);
        assert_eq!(e.state(1), &[-2.0, -3.0]);
        assert_eq!(e.action(2), &[106.0, 107.0, 108.0]);
        // Truncated: refused with both lengths.
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 4]).unwrap();
        assert!(matches!(EpisodeLatents::open(&p), Err(CacheError::Length { .. })));
        assert!(matches!(write_episode(&p, &h, &lat[1..], &st, &ac), Err(CacheError::Shape { field: "latents", .. })));
        // FNV-1a 64 of "a", from the reference table.
        assert_eq!(fnv1a_hex(b"a"), "af63dc4c8601ec8c");
    }

    #[test]
    fn floats_are_read_in_place_when_aligned_and_copied_when_not() {
        // 1.0 and -2.5 (little-endian) at offset 4 of a u32-aligned buffer, so aligned, and at
        // offset 5 of another, so not.
        let values: Vec<u8> = [1.0f32, -2.5].iter().flat_map(|v| v.to_le_bytes()).collect();
        let mut words = [0u32; 4];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        bytes[4..12].copy_from_slice(&values);
        let aligned = le_f32s(&bytes[4..12]);
        assert!(matches!(aligned, Cow::Borrowed(_)));
        assert_eq!(&*aligned, &[1.0, -2.5]);
        let mut words = [0u32; 4];
        let bytes: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        bytes[5..13].copy_from_slice(&values);
        let copied = le_f32s(&bytes[5..13]);
        assert!(matches!(copied, Cow::Owned(_)));
        assert_eq!(&*copied, &[1.0, -2.5]);
    }
}
