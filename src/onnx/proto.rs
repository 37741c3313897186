//! The subset of the public ONNX protobuf schema that dmat reads and writes,
//! declared with `prost`'s derive so the build needs no `protoc`. Field
//! numbers follow the ONNX IR specification; fields we never use (training
//! info, functions, sparse tensors, subgraph attributes) are left undeclared
//! and are skipped when decoding.

use prost::Message;

/// `TensorProto.DataType` values used here.
pub mod data_type {
    pub const FLOAT: i32 = 1;
    pub const INT32: i32 = 6;
    pub const INT64: i32 = 7;
    pub const BOOL: i32 = 9;
    pub const DOUBLE: i32 = 11;
}

/// `AttributeProto.AttributeType` values.
pub mod attribute_type {
    pub const FLOAT: i32 = 1;
    pub const INT: i32 = 2;
    pub const STRING: i32 = 3;
    pub const TENSOR: i32 = 4;
    pub const GRAPH: i32 = 5;
    pub const FLOATS: i32 = 6;
    pub const INTS: i32 = 7;
    pub const STRINGS: i32 = 8;
}

#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(string, tag = "4")]
    pub domain: String,
    #[prost(int64, tag = "5")]
    pub model_version: i64,
    #[prost(string, tag = "6")]
    pub doc_string: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    pub domain: String,
    #[prost(int64, tag = "2")]
    pub version: i64,
}

#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    pub key: String,
    #[prost(string, tag = "2")]
    pub value: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    #[prost(string, tag = "10")]
    pub doc_string: String,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "13")]
    pub value_info: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    #[prost(string, tag = "3")]
    pub name: String,
    #[prost(string, tag = "4")]
    pub op_type: String,
    #[prost(string, tag = "7")]
    pub domain: String,
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
    #[prost(string, tag = "6")]
    pub doc_string: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(int32, tag = "20")]
    pub r#type: i32,
    #[prost(float, tag = "2")]
    pub f: f32,
    #[prost(int64, tag = "3")]
    pub i: i64,
    #[prost(bytes = "vec", tag = "4")]
    pub s: Vec<u8>,
    #[prost(message, optional, tag = "5")]
    pub t: Option<TensorProto>,
    #[prost(float, repeated, tag = "7")]
    pub floats: Vec<f32>,
    #[prost(int64, repeated, tag = "8")]
    pub ints: Vec<i64>,
    #[prost(bytes = "vec", repeated, tag = "9")]
    pub strings: Vec<Vec<u8>>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
    #[prost(string, tag = "3")]
    pub doc_string: String,
}

#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    #[prost(oneof = "type_proto::Value", tags = "1")]
    pub value: Option<type_proto::Value>,
    #[prost(string, tag = "6")]
    pub denotation: String,
}

pub mod type_proto {
    #[derive(Clone, PartialEq, prost::Oneof)]
    pub enum Value {
        #[prost(message, tag = "1")]
        TensorType(Tensor),
    }

    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Tensor {
        #[prost(int32, tag = "1")]
        pub elem_type: i32,
        #[prost(message, optional, tag = "2")]
        pub shape: Option<super::TensorShapeProto>,
    }
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<tensor_shape_proto::Dimension>,
}

pub mod tensor_shape_proto {
    #[derive(Clone, PartialEq, prost::Message)]
    pub struct Dimension {
        #[prost(oneof = "dimension::Value", tags = "1, 2")]
        pub value: Option<dimension::Value>,
        #[prost(string, tag = "3")]
        pub denotation: String,
    }

    pub mod dimension {
        #[derive(Clone, PartialEq, prost::Oneof)]
        pub enum Value {
            #[prost(int64, tag = "1")]
            DimValue(i64),
            #[prost(string, tag = "2")]
            DimParam(String),
        }
    }
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    #[prost(float, repeated, tag = "4")]
    pub float_data: Vec<f32>,
    #[prost(int32, repeated, tag = "5")]
    pub int32_data: Vec<i32>,
    #[prost(int64, repeated, tag = "7")]
    pub int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    pub name: String,
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
    #[prost(double, repeated, tag = "10")]
    pub double_data: Vec<f64>,
    #[prost(string, tag = "12")]
    pub doc_string: String,
    #[prost(message, repeated, tag = "13")]
    pub external_data: Vec<StringStringEntryProto>,
    #[prost(int32, tag = "14")]
    pub data_location: i32,
}

/// Dimension of a declared value: a fixed size, a named (symbolic) size, or unknown.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DeclaredDim {
    Fixed(i64),
    Symbolic(String),
    Unknown,
}

impl ValueInfoProto {
    /// A float tensor value with the given shape; `None` dims become a symbolic `N`.
    pub fn float_tensor(name: &str, dims: &[Option<i64>]) -> Self {
        use tensor_shape_proto::{Dimension, dimension};
        let dim = dims
            .iter()
            .map(|d| Dimension {
                value: Some(match d {
                    Some(v) => dimension::Value::DimValue(*v),
                    None => dimension::Value::DimParam("N".into()),
                }),
                denotation: String::new(),
            })
            .collect();
        ValueInfoProto {
            name: name.into(),
            r#type: Some(TypeProto {
                value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                    elem_type: data_type::FLOAT,
                    shape: Some(TensorShapeProto { dim }),
                })),
                denotation: String::new(),
            }),
            doc_string: String::new(),
        }
    }

    /// Element type of a tensor value, if declared.
    pub fn elem_type(&self) -> Option<i32> {
        match self.r#type.as_ref()?.value.as_ref()? {
            type_proto::Value::TensorType(t) => Some(t.elem_type),
        }
    }

    /// Declared shape of a tensor value (`None` when no shape is declared).
    pub fn declared_shape(&self) -> Option<Vec<DeclaredDim>> {
        use tensor_shape_proto::dimension::Value;
        let type_proto::Value::TensorType(t) = self.r#type.as_ref()?.value.as_ref()?;
        let shape = t.shape.as_ref()?;
        Some(
            shape
                .dim
                .iter()
                .map(|d| match &d.value {
                    Some(Value::DimValue(v)) => DeclaredDim::Fixed(*v),
                    Some(Value::DimParam(p)) => DeclaredDim::Symbolic(p.clone()),
                    None => DeclaredDim::Unknown,
                })
                .collect(),
        )
    }
}

impl AttributeProto {
    pub fn int(name: &str, v: i64) -> Self {
        AttributeProto {
            name: name.into(),
            r#type: attribute_type::INT,
            i: v,
            ..Default::default()
        }
    }

    pub fn float(name: &str, v: f32) -> Self {
        AttributeProto {
            name: name.into(),
            r#type: attribute_type::FLOAT,
            f: v,
            ..Default::default()
        }
    }

    pub fn ints(name: &str, v: &[i64]) -> Self {
        AttributeProto {
            name: name.into(),
            r#type: attribute_type::INTS,
            ints: v.to_vec(),
            ..Default::default()
        }
    }

    pub fn tensor(name: &str, t: TensorProto) -> Self {
        AttributeProto {
            name: name.into(),
            r#type: attribute_type::TENSOR,
            t: Some(t),
            ..Default::default()
        }
    }
}

impl NodeProto {
    /// A default-domain node with one output, named `name`.
    pub fn new(
        op: &str,
        name: &str,
        inputs: &[&str],
        output: &str,
        attribute: Vec<AttributeProto>,
    ) -> Self {
        NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.to_string()],
            name: name.into(),
            op_type: op.into(),
            attribute,
            ..Default::default()
        }
    }
}

impl TensorProto {
    /// A float tensor holding `data` with shape `dims`, stored as raw little-endian bytes.
    pub fn from_f32(name: &str, dims: &[usize], data: &[f32]) -> Self {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: data_type::FLOAT,
            name: name.into(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        }
    }

    /// An int64 tensor (shapes, axes, indices).
    pub fn from_i64(name: &str, dims: &[usize], data: &[i64]) -> Self {
        debug_assert_eq!(dims.iter().product::<usize>(), data.len());
        TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: data_type::INT64,
            name: name.into(),
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        }
    }

    fn element_count(&self) -> Result<usize, String> {
        self.dims.iter().try_fold(1usize, |acc, &d| {
            if d < 0 {
                Err(format!("negative dimension {d}"))
            } else {
                acc.checked_mul(d as usize)
                    .ok_or_else(|| "dimension product overflows".to_string())
            }
        })
    }

    /// The values as f32, whichever numeric encoding the file used.
    pub fn to_f32(&self) -> Result<Vec<f32>, String> {
        if !self.external_data.is_empty() || self.data_location == 1 {
            return Err(format!(
                "tensor `{}` uses external data, which is not supported",
                self.name
            ));
        }
        let n = self.element_count()?;
        let out: Vec<f32> = match self.data_type {
            data_type::FLOAT if !self.raw_data.is_empty() => raw_chunks::<4>(&self.raw_data)
                .map(f32::from_le_bytes)
                .collect(),
            data_type::FLOAT => self.float_data.clone(),
            data_type::DOUBLE if !self.raw_data.is_empty() => raw_chunks::<8>(&self.raw_data)
                .map(|b| f64::from_le_bytes(b) as f32)
                .collect(),
            data_type::DOUBLE => self.double_data.iter().map(|&v| v as f32).collect(),
            data_type::INT64 | data_type::INT32 => {
                self.to_i64()?.into_iter().map(|v| v as f32).collect()
            }
            t => {
                return Err(format!(
                    "tensor `{}` has unsupported data type {t}",
                    self.name
                ));
            }
        };
        if out.len() != n {
            return Err(format!(
                "tensor `{}` holds {} values but its dims {:?} need {n}",
                self.name,
                out.len(),
                self.dims
            ));
        }
        Ok(out)
    }

    /// The values as i64 (shapes, axes, indices), whichever integer encoding the file used.
    pub fn to_i64(&self) -> Result<Vec<i64>, String> {
        let n = self.element_count()?;
        let out: Vec<i64> = match self.data_type {
            data_type::INT64 if !self.raw_data.is_empty() => raw_chunks::<8>(&self.raw_data)
                .map(i64::from_le_bytes)
                .collect(),
            data_type::INT64 => self.int64_data.clone(),
            data_type::INT32 if !self.raw_data.is_empty() => raw_chunks::<4>(&self.raw_data)
                .map(|b| i32::from_le_bytes(b) as i64)
                .collect(),
            data_type::INT32 => self.int32_data.iter().map(|&v| v as i64).collect(),
            t => {
                return Err(format!(
                    "tensor `{}` has data type {t}, expected an integer type",
                    self.name
                ));
            }
        };
        if out.len() != n {
            return Err(format!(
                "tensor `{}` holds {} values but its dims {:?} need {n}",
                self.name,
                out.len(),
                self.dims
            ));
        }
        Ok(out)
    }
}

fn raw_chunks<const W: usize>(raw: &[u8]) -> impl Iterator<Item = [u8; W]> + '_ {
    raw.chunks_exact(W).map(|c| {
        let mut b = [0u8; W];
        b.copy_from_slice(c);
        b
    })
}

/// ONNX IR version of the models dmat writes (ONNX 1.10+ readers accept it).
pub const IR_VERSION: i64 = 8;
/// Default-domain opset of the models dmat writes.
pub const OPSET: i64 = 17;

/// Wraps a graph into a model with dmat's IR version, opset and producer.
pub fn model_from_graph(graph: GraphProto) -> ModelProto {
    ModelProto {
        ir_version: IR_VERSION,
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET,
        }],
        producer_name: "dmat".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        graph: Some(graph),
        ..Default::default()
    }
}

/// Decodes a serialized ONNX model.
pub fn decode_model(bytes: &[u8]) -> Result<ModelProto, prost::DecodeError> {
    ModelProto::decode(bytes)
}

/// Serializes an ONNX model.
pub fn encode_model(model: &ModelProto) -> Vec<u8> {
    model.encode_to_vec()
}

/// The opset version a model imports for the default (`ai.onnx`) domain.
pub fn default_opset(model: &ModelProto) -> Option<i64> {
    model
        .opset_import
        .iter()
        .find(|o| o.domain.is_empty() || o.domain == "ai.onnx")
        .map(|o| o.version)
}
