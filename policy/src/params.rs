//! Named tensors ↔ safetensors bytes, and strict loading.
//!
//! Strict means: the file holds exactly the network's tensors, each with the network's shape
//! and dtype; otherwise the error names what does not match (missing, unexpected, or the
//! first shape difference) and nothing is copied.

use std::collections::{BTreeMap, HashMap};

use opg_common::files::{read_bounded, BoundedReadError};
use safetensors::tensor::{Dtype, SafeTensors, View};
use tch::{Kind, Tensor};

use crate::error::{PolicyError, TorchContext};

/// Largest parameter file read, bytes.
pub const MAX_PARAMS_BYTES: u64 = 1 << 30;

struct Bytes {
    dtype: Dtype,
    shape: Vec<usize>,
    data: Vec<u8>,
}

impl View for &Bytes {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.data)
    }
    fn data_len(&self) -> usize {
        self.data.len()
    }
}

fn dtype_of(kind: Kind) -> Result<Dtype, String> {
    Ok(match kind {
        Kind::Float => Dtype::F32,
        Kind::Double => Dtype::F64,
        Kind::Half => Dtype::F16,
        Kind::BFloat16 => Dtype::BF16,
        Kind::Int64 => Dtype::I64,
        Kind::Int => Dtype::I32,
        Kind::Uint8 => Dtype::U8,
        other => return Err(format!("dtype {other:?} is not saved")),
    })
}

fn kind_of(dtype: Dtype) -> Result<Kind, String> {
    Ok(match dtype {
        Dtype::F32 => Kind::Float,
        Dtype::F64 => Kind::Double,
        Dtype::F16 => Kind::Half,
        Dtype::BF16 => Kind::BFloat16,
        Dtype::I64 => Kind::Int64,
        Dtype::I32 => Kind::Int,
        Dtype::U8 => Kind::Uint8,
        other => return Err(format!("dtype {other:?} is not read")),
    })
}

/// Serialises named tensors (any device) with string metadata into safetensors bytes.
pub fn to_safetensors(
    tensors: &[(String, Tensor)],
    metadata: BTreeMap<String, String>,
) -> Result<Vec<u8>, PolicyError> {
    let mut owned = Vec::with_capacity(tensors.len());
    for (name, t) in tensors {
        let t = t.to_device(tch::Device::Cpu).contiguous();
        let dtype = dtype_of(t.kind()).map_err(|e| PolicyError::params(name, e))?;
        let numel = t.numel();
        let mut data = vec![0u8; numel * t.kind().elt_size_in_bytes()];
        t.f_copy_data_u8(&mut data, numel)
            .ctx(|| format!("copying tensor {name}"))?;
        owned.push((
            name.clone(),
            Bytes {
                dtype,
                shape: t.size().iter().map(|&d| d as usize).collect(),
                data,
            },
        ));
    }
    let views = owned.iter().map(|(n, b)| (n.as_str(), b));
    let metadata: HashMap<String, String> = metadata.into_iter().collect();
    safetensors::tensor::serialize(views, &Some(metadata))
        .map_err(|e| PolicyError::params("safetensors", format!("{e:?}")))
}

/// A parsed file: its metadata and tensors (CPU).
#[derive(Debug)]
pub struct ParamsFile {
    /// The header's string metadata.
    pub metadata: BTreeMap<String, String>,
    /// Tensors in file order.
    pub tensors: Vec<(String, Tensor)>,
}

/// Parses safetensors bytes; `origin` names them in errors.
pub fn from_safetensors(bytes: &[u8], origin: &str) -> Result<ParamsFile, PolicyError> {
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| PolicyError::params(origin, format!("not a safetensors file: {e:?}")))?;
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| PolicyError::params(origin, format!("not a safetensors file: {e:?}")))?;
    let metadata = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let mut tensors = Vec::new();
    for (name, view) in st.tensors() {
        let kind = kind_of(view.dtype())
            .map_err(|e| PolicyError::params(origin, format!("tensor `{name}`: {e}")))?;
        let shape: Vec<i64> = view.shape().iter().map(|&d| d as i64).collect();
        let t = Tensor::f_from_data_size(view.data(), &shape, kind)
            .ctx(|| format!("{origin}: tensor `{name}`"))?;
        tensors.push((name, t));
    }
    Ok(ParamsFile { metadata, tensors })
}

/// The bytes of a parameter file (at most [`MAX_PARAMS_BYTES`]) and the name errors give it.
pub fn read_params_bytes(path: &std::path::Path) -> Result<(Vec<u8>, String), PolicyError> {
    let origin = path.display().to_string();
    match read_bounded(path, MAX_PARAMS_BYTES) {
        Ok(bytes) => Ok((bytes, origin)),
        Err(BoundedReadError::Io(source)) => Err(PolicyError::Io {
            path: origin,
            source,
        }),
        Err(e @ BoundedReadError::TooLarge { .. }) => {
            Err(PolicyError::params(&origin, e.to_string()))
        }
    }
}

/// Reads and parses a safetensors file, bounded in size.
pub fn read_safetensors_file(path: &std::path::Path) -> Result<ParamsFile, PolicyError> {
    let (bytes, origin) = read_params_bytes(path)?;
    from_safetensors(&bytes, &origin)
}

/// The tensors by name; a name twice is an error.
pub fn tensors_by_name(
    file: &ParamsFile,
    origin: &str,
) -> Result<HashMap<String, Tensor>, PolicyError> {
    let mut map = HashMap::with_capacity(file.tensors.len());
    for (n, t) in &file.tensors {
        if map.insert(n.clone(), t.shallow_clone()).is_some() {
            return Err(PolicyError::params(origin, format!("tensor `{n}` twice")));
        }
    }
    Ok(map)
}

/// Copies `src` into `dst` exactly: same names, shapes and dtypes, or an error naming the
/// difference before anything is copied.
pub fn copy_strict(
    dst: &BTreeMap<String, Tensor>,
    src: &HashMap<String, Tensor>,
    origin: &str,
) -> Result<(), PolicyError> {
    let mut missing: Vec<&String> = dst.keys().filter(|n| !src.contains_key(*n)).collect();
    let mut unexpected: Vec<&String> = src.keys().filter(|n| !dst.contains_key(*n)).collect();
    if !missing.is_empty() || !unexpected.is_empty() {
        missing.sort();
        unexpected.sort();
        let list = |v: &[&String]| {
            let shown: Vec<&str> = v.iter().take(4).map(|s| s.as_str()).collect();
            let more = v.len().saturating_sub(4);
            if more > 0 {
                format!("{} and {more} more", shown.join(", "))
            } else {
                shown.join(", ")
            }
        };
        let mut parts = Vec::new();
        if !missing.is_empty() {
            parts.push(format!("missing {}: {}", missing.len(), list(&missing)));
        }
        if !unexpected.is_empty() {
            parts.push(format!(
                "unexpected {}: {}",
                unexpected.len(),
                list(&unexpected)
            ));
        }
        return Err(PolicyError::params(
            origin,
            format!("tensors do not match the network ({})", parts.join("; ")),
        ));
    }
    for (name, d) in dst {
        let s = &src[name];
        let (file, network) = ((s.size(), s.kind()), (d.size(), d.kind()));
        if file != network {
            return Err(PolicyError::params(
                origin,
                format!("tensor `{name}`: file (shape, dtype) {file:?}, network {network:?}"),
            ));
        }
    }
    tch::no_grad(|| {
        for (name, d) in dst {
            let mut d = d.shallow_clone();
            d.f_copy_(&src[name])
                .ctx(|| format!("{origin}: copying `{name}`"))?;
        }
        Ok(())
    })
}
