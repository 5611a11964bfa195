//! Tensors as the Open Inference Protocol carries them: a name, a datatype, a
//! shape and the data. Both transports convert to one form, the raw layout of
//! the binary extensions (little-endian, row-major; a BYTES element is a 4-byte
//! little-endian length and then its bytes), so shape and size are checked in
//! one place whichever way the data came.

use serde_json::Value;

use crate::proto::inference as pb;
use crate::service::ServiceError;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Datatype {
    Bool,
    Uint8,
    Uint16,
    Uint32,
    Uint64,
    Int8,
    Int16,
    Int32,
    Int64,
    Fp16,
    Fp32,
    Fp64,
    Bytes,
    Bf16,
}

const ALL: [(Datatype, &str); 14] = [
    (Datatype::Bool, "BOOL"),
    (Datatype::Uint8, "UINT8"),
    (Datatype::Uint16, "UINT16"),
    (Datatype::Uint32, "UINT32"),
    (Datatype::Uint64, "UINT64"),
    (Datatype::Int8, "INT8"),
    (Datatype::Int16, "INT16"),
    (Datatype::Int32, "INT32"),
    (Datatype::Int64, "INT64"),
    (Datatype::Fp16, "FP16"),
    (Datatype::Fp32, "FP32"),
    (Datatype::Fp64, "FP64"),
    (Datatype::Bytes, "BYTES"),
    (Datatype::Bf16, "BF16"),
];

impl Datatype {
    pub fn parse(s: &str) -> Result<Datatype, ServiceError> {
        ALL.iter()
            .find(|(_, n)| *n == s)
            .map(|(d, _)| *d)
            .ok_or_else(|| ServiceError::invalid(format!("unknown datatype {s:?}")))
    }

    pub fn name(self) -> &'static str {
        ALL.iter().find(|(d, _)| *d == self).map_or("", |(_, n)| n)
    }

    /// Bytes per element; `None` for BYTES, whose elements vary.
    pub fn element_size(self) -> Option<usize> {
        use Datatype::*;
        Some(match self {
            Bool | Uint8 | Int8 => 1,
            Uint16 | Int16 | Fp16 | Bf16 => 2,
            Uint32 | Int32 | Fp32 => 4,
            Uint64 | Int64 | Fp64 => 8,
            Bytes => return None,
        })
    }

    /// Triton's `DataType` enum value in a model configuration.
    pub fn config_type(self) -> pb::DataType {
        use Datatype::*;
        match self {
            Bool => pb::DataType::TypeBool,
            Uint8 => pb::DataType::TypeUint8,
            Uint16 => pb::DataType::TypeUint16,
            Uint32 => pb::DataType::TypeUint32,
            Uint64 => pb::DataType::TypeUint64,
            Int8 => pb::DataType::TypeInt8,
            Int16 => pb::DataType::TypeInt16,
            Int32 => pb::DataType::TypeInt32,
            Int64 => pb::DataType::TypeInt64,
            Fp16 => pb::DataType::TypeFp16,
            Fp32 => pb::DataType::TypeFp32,
            Fp64 => pb::DataType::TypeFp64,
            Bytes => pb::DataType::TypeString,
            Bf16 => pb::DataType::TypeBf16,
        }
    }
}

/// A tensor with its data in the raw layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub name: String,
    pub datatype: Datatype,
    pub shape: Vec<i64>,
    pub data: Vec<u8>,
}

/// Elements a shape holds; negative dimensions are refused.
pub fn element_count(name: &str, shape: &[i64]) -> Result<usize, ServiceError> {
    shape.iter().try_fold(1usize, |n, &d| {
        let d = usize::try_from(d).map_err(|_| {
            ServiceError::invalid(format!(
                "input {name:?}: shape {shape:?} has a negative dimension"
            ))
        })?;
        n.checked_mul(d).ok_or_else(|| {
            ServiceError::invalid(format!("input {name:?}: shape {shape:?} is too large"))
        })
    })
}

impl Tensor {
    pub fn fp32(name: &str, shape: Vec<i64>, values: &[f32]) -> Tensor {
        Tensor {
            name: name.into(),
            datatype: Datatype::Fp32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    pub fn fp64(name: &str, shape: Vec<i64>, values: &[f64]) -> Tensor {
        Tensor {
            name: name.into(),
            datatype: Datatype::Fp64,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    pub fn int32(name: &str, shape: Vec<i64>, values: &[i32]) -> Tensor {
        Tensor {
            name: name.into(),
            datatype: Datatype::Int32,
            shape,
            data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// The data holds exactly what the shape and datatype say.
    pub fn check_size(&self) -> Result<(), ServiceError> {
        let n = element_count(&self.name, &self.shape)?;
        match self.datatype.element_size() {
            Some(size) => {
                let want = n.saturating_mul(size);
                if self.data.len() != want {
                    return Err(ServiceError::invalid(format!(
                        "input {:?}: shape {:?} of {} needs {want} bytes, got {}",
                        self.name,
                        self.shape,
                        self.datatype.name(),
                        self.data.len()
                    )));
                }
            }
            None => {
                let got = split_bytes(&self.name, &self.data)?.len();
                if got != n {
                    return Err(ServiceError::invalid(format!(
                        "input {:?}: shape {:?} holds {n} BYTES elements, got {got}",
                        self.name, self.shape
                    )));
                }
            }
        }
        Ok(())
    }
}

/// The elements of serialized BYTES data.
pub fn split_bytes<'a>(name: &str, mut data: &'a [u8]) -> Result<Vec<&'a [u8]>, ServiceError> {
    let mut out = Vec::new();
    while !data.is_empty() {
        let bad = || {
            ServiceError::invalid(format!(
                "input {name:?}: BYTES data is cut short (each element is a 4-byte \
                 little-endian length, then that many bytes)"
            ))
        };
        let (len, rest) = data.split_first_chunk::<4>().ok_or_else(bad)?;
        let len = u32::from_le_bytes(*len) as usize;
        if rest.len() < len {
            return Err(bad());
        }
        out.push(&rest[..len]);
        data = &rest[len..];
    }
    Ok(out)
}

pub fn join_bytes<'a>(items: impl IntoIterator<Item = &'a [u8]>) -> Vec<u8> {
    let mut out = Vec::new();
    for it in items {
        out.extend_from_slice(&(it.len() as u32).to_le_bytes());
        out.extend_from_slice(it);
    }
    out
}

/// Nested or flat JSON arrays, flattened in row-major order.
fn flatten<'a>(v: &'a Value, out: &mut Vec<&'a Value>) {
    match v {
        Value::Array(items) => items.iter().for_each(|i| flatten(i, out)),
        other => out.push(other),
    }
}

/// A REST tensor's `data` in the raw layout.
pub fn from_json(name: &str, datatype: Datatype, data: &Value) -> Result<Vec<u8>, ServiceError> {
    let mut flat = Vec::new();
    flatten(data, &mut flat);
    let bad = |v: &Value| {
        ServiceError::invalid(format!(
            "input {name:?}: {v} is not a {} value",
            datatype.name()
        ))
    };
    let mut out = Vec::new();
    for v in flat {
        use Datatype::*;
        match datatype {
            Bytes => {
                let s = v.as_str().ok_or_else(|| bad(v))?;
                out.extend_from_slice(&(s.len() as u32).to_le_bytes());
                out.extend_from_slice(s.as_bytes());
            }
            Bool => out.push(v.as_bool().ok_or_else(|| bad(v))? as u8),
            Fp32 => out.extend((v.as_f64().ok_or_else(|| bad(v))? as f32).to_le_bytes()),
            Fp64 => out.extend(v.as_f64().ok_or_else(|| bad(v))?.to_le_bytes()),
            Uint8 | Uint16 | Uint32 | Uint64 => {
                let x = v.as_u64().ok_or_else(|| bad(v))?;
                let size = datatype.element_size().unwrap_or(8);
                if size < 8 && x >> (8 * size) != 0 {
                    return Err(bad(v));
                }
                out.extend_from_slice(&x.to_le_bytes()[..size]);
            }
            Int8 | Int16 | Int32 | Int64 => {
                let x = v.as_i64().ok_or_else(|| bad(v))?;
                let size = datatype.element_size().unwrap_or(8);
                let bits = 8 * size as u32;
                if bits < 64 && (x < -(1i64 << (bits - 1)) || x >= 1i64 << (bits - 1)) {
                    return Err(bad(v));
                }
                out.extend_from_slice(&x.to_le_bytes()[..size]);
            }
            Fp16 | Bf16 => {
                return Err(ServiceError::invalid(format!(
                    "input {name:?}: {} data in JSON is not supported; send it as binary data",
                    datatype.name()
                )))
            }
        }
    }
    Ok(out)
}

/// An output's data as a flat JSON array (NaN and infinities become null,
/// which JSON readers such as numpy turn back into NaN).
pub fn to_json(t: &Tensor) -> Value {
    let num = |x: f64| serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number);
    let values: Vec<Value> = match t.datatype {
        Datatype::Fp32 => t
            .data
            .chunks_exact(4)
            .map(|c| num(f32::from_le_bytes(c.try_into().unwrap()) as f64))
            .collect(),
        Datatype::Fp64 => t
            .data
            .chunks_exact(8)
            .map(|c| num(f64::from_le_bytes(c.try_into().unwrap())))
            .collect(),
        Datatype::Int32 => t
            .data
            .chunks_exact(4)
            .map(|c| Value::from(i32::from_le_bytes(c.try_into().unwrap())))
            .collect(),
        Datatype::Bytes => split_bytes(&t.name, &t.data)
            .unwrap_or_default()
            .into_iter()
            .map(|b| Value::from(String::from_utf8_lossy(b)))
            .collect(),
        // graspd's outputs are FP32, FP64 and INT32 only.
        _ => Vec::new(),
    };
    Value::Array(values)
}

/// A gRPC tensor's typed `contents` in the raw layout.
pub fn from_contents(
    name: &str,
    datatype: Datatype,
    c: &pb::InferTensorContents,
) -> Result<Vec<u8>, ServiceError> {
    use Datatype::*;
    let narrow = |bits: u32, vals: &[i32]| -> Result<Vec<u8>, ServiceError> {
        let size = (bits / 8) as usize;
        vals.iter()
            .map(|&x| {
                let ok = if matches!(datatype, Int8 | Int16) {
                    x >= -(1 << (bits - 1)) && x < 1 << (bits - 1)
                } else {
                    x >= 0 && (x as i64) < 1i64 << bits
                };
                ok.then(|| x.to_le_bytes()[..size].to_vec()).ok_or_else(|| {
                    ServiceError::invalid(format!(
                        "input {name:?}: {x} does not fit {}",
                        datatype.name()
                    ))
                })
            })
            .collect::<Result<Vec<_>, _>>()
            .map(|v| v.concat())
    };
    Ok(match datatype {
        Bool => c.bool_contents.iter().map(|&b| b as u8).collect(),
        // The protocol carries 8- and 16-bit integers in the 32-bit fields.
        Uint8 => {
            let v: Vec<i32> = c
                .uint_contents
                .iter()
                .map(|&x| x.min(i32::MAX as u32) as i32)
                .collect();
            narrow(8, &v)?
        }
        Uint16 => {
            let v: Vec<i32> = c
                .uint_contents
                .iter()
                .map(|&x| x.min(i32::MAX as u32) as i32)
                .collect();
            narrow(16, &v)?
        }
        Int8 => narrow(8, &c.int_contents)?,
        Int16 => narrow(16, &c.int_contents)?,
        Uint32 => c
            .uint_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Int32 => c
            .int_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Uint64 => c
            .uint64_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Int64 => c
            .int64_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Fp32 => c
            .fp32_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Fp64 => c
            .fp64_contents
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect(),
        Bytes => join_bytes(c.bytes_contents.iter().map(Vec::as_slice)),
        Fp16 | Bf16 => {
            return Err(ServiceError::invalid(format!(
                "input {name:?}: {} has no typed contents field; send it in raw_input_contents",
                datatype.name()
            )))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_round_trip_and_truncation() {
        let items: [&[u8]; 3] = [b"png", b"", b"tiff!"];
        let raw = join_bytes(items);
        assert_eq!(split_bytes("x", &raw).unwrap(), items);
        let err = split_bytes("x", &raw[..raw.len() - 1]).unwrap_err();
        assert!(err.to_string().contains("cut short"), "{err}");
    }

    #[test]
    fn json_data_flattens_and_checks_ranges() {
        let v: Value = serde_json::json!([[1, 2], [3, 255]]);
        assert_eq!(
            from_json("RGB", Datatype::Uint8, &v).unwrap(),
            [1, 2, 3, 255]
        );
        let v: Value = serde_json::json!([256]);
        let e = from_json("RGB", Datatype::Uint8, &v).unwrap_err();
        assert!(e.to_string().contains("is not a UINT8 value"), "{e}");
        let v: Value = serde_json::json!([0.5, -1.0]);
        let raw = from_json("DEPTH", Datatype::Fp32, &v).unwrap();
        assert_eq!(
            raw,
            [0.5f32.to_le_bytes(), (-1.0f32).to_le_bytes()].concat()
        );
    }

    #[test]
    fn size_is_checked_against_shape() {
        let t = Tensor {
            name: "DEPTH".into(),
            datatype: Datatype::Fp32,
            shape: vec![1, 2, 3],
            data: vec![0; 24],
        };
        t.check_size().unwrap();
        let short = Tensor {
            data: vec![0; 20],
            ..t.clone()
        };
        let e = short.check_size().unwrap_err().to_string();
        assert!(e.contains("needs 24 bytes, got 20"), "{e}");
        let neg = Tensor {
            shape: vec![1, -2, 3],
            ..t
        };
        assert!(neg
            .check_size()
            .unwrap_err()
            .to_string()
            .contains("negative"));
    }

    #[test]
    fn nan_outputs_are_json_null() {
        let t = Tensor::fp64("POSES", vec![2], &[f64::NAN, 1.5]);
        assert_eq!(to_json(&t), serde_json::json!([null, 1.5]));
    }

    #[test]
    fn typed_contents_become_raw() {
        let c = pb::InferTensorContents {
            uint_contents: vec![1, 200],
            ..Default::default()
        };
        assert_eq!(from_contents("RGB", Datatype::Uint8, &c).unwrap(), [1, 200]);
        let c = pb::InferTensorContents {
            uint_contents: vec![300],
            ..Default::default()
        };
        assert!(from_contents("RGB", Datatype::Uint8, &c).is_err());
        assert_eq!(Datatype::parse("FP32").unwrap().name(), "FP32");
        assert!(Datatype::parse("FLOAT").is_err());
    }
}
