//! A protobuf encoder for the few ONNX messages an exported detector needs, written by hand
//! (no protobuf code generator in the build). Field numbers are those of `onnx/onnx.proto`.
//!
//! Repeated scalar fields are written unpacked (proto2's default for `onnx.proto`); tensor
//! values go in `raw_data` (little-endian), which every runtime reads.

/// Protobuf wire types.
const VARINT: u8 = 0;
const FIXED32: u8 = 5;
const LEN: u8 = 2;

/// ONNX `TensorProto.DataType` values used here.
pub mod dtype {
    /// 32-bit float.
    pub const FLOAT: i32 = 1;
    /// 64-bit signed integer.
    pub const INT64: i32 = 7;
}

/// The IR version written: 8 goes with opset 17 (onnx 1.12).
pub const IR_VERSION: i64 = 8;

/// An append-only protobuf message buffer.
#[derive(Default, Debug, Clone)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// The encoded bytes.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.buf.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.buf.push(v as u8);
    }

    fn key(&mut self, field: u32, wire: u8) {
        self.varint(((field as u64) << 3) | wire as u64);
    }

    /// An `int64`/`int32`/enum field (negative values as ten-byte two's complement).
    pub fn int(&mut self, field: u32, v: i64) {
        self.key(field, VARINT);
        self.varint(v as u64);
    }

    /// A `float` field.
    pub fn float(&mut self, field: u32, v: f32) {
        self.key(field, FIXED32);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `bytes` field.
    pub fn bytes(&mut self, field: u32, v: &[u8]) {
        self.key(field, LEN);
        self.varint(v.len() as u64);
        self.buf.extend_from_slice(v);
    }

    /// A `string` field.
    pub fn string(&mut self, field: u32, v: &str) {
        self.bytes(field, v.as_bytes());
    }

    /// An embedded message field.
    pub fn message(&mut self, field: u32, m: &Writer) {
        self.bytes(field, &m.buf);
    }
}

/// A dense constant: `TensorProto` with its values in `raw_data`.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorProto {
    /// The initializer's name.
    pub name: String,
    /// Dimensions (empty for a scalar).
    pub dims: Vec<i64>,
    /// [`dtype::FLOAT`] or [`dtype::INT64`].
    pub data_type: i32,
    /// Little-endian values.
    pub raw: Vec<u8>,
}

impl TensorProto {
    /// An f32 tensor.
    pub fn f32(name: &str, dims: &[usize], values: &[f32]) -> Self {
        Self {
            name: name.to_string(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: dtype::FLOAT,
            raw: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// An i64 tensor.
    pub fn i64(name: &str, dims: &[usize], values: &[i64]) -> Self {
        Self {
            name: name.to_string(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: dtype::INT64,
            raw: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        }
    }

    /// The encoded message.
    pub fn encode(&self) -> Writer {
        let mut w = Writer::default();
        for &d in &self.dims {
            w.int(1, d);
        }
        w.int(2, self.data_type as i64);
        w.string(8, &self.name);
        w.bytes(9, &self.raw);
        w
    }
}

/// A node attribute (`AttributeProto`), the kinds the exporter uses.
#[derive(Debug, Clone, PartialEq)]
pub enum AttrValue {
    /// `FLOAT` (type 1, field `f`).
    Float(f32),
    /// `INT` (type 2, field `i`).
    Int(i64),
    /// `STRING` (type 3, field `s`).
    String(String),
    /// `INTS` (type 7, field `ints`).
    Ints(Vec<i64>),
}

/// A named attribute.
#[derive(Debug, Clone, PartialEq)]
pub struct Attribute {
    /// The attribute's name (`kernel_shape`, `alpha`, ...).
    pub name: String,
    /// Its value.
    pub value: AttrValue,
}

impl Attribute {
    /// The encoded message.
    pub fn encode(&self) -> Writer {
        let mut w = Writer::default();
        w.string(1, &self.name);
        match &self.value {
            AttrValue::Float(v) => {
                w.float(2, *v);
                w.int(20, 1);
            }
            AttrValue::Int(v) => {
                w.int(3, *v);
                w.int(20, 2);
            }
            AttrValue::String(s) => {
                w.bytes(4, s.as_bytes());
                w.int(20, 3);
            }
            AttrValue::Ints(vs) => {
                for &v in vs {
                    w.int(8, v);
                }
                w.int(20, 7);
            }
        }
        w
    }
}

/// An operator application (`NodeProto`) in the default ONNX domain.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeProto {
    /// Unique node name (the module path it comes from).
    pub name: String,
    /// The operator (`Conv`, `Sigmoid`, ...).
    pub op_type: String,
    /// Input value names (an empty string skips an optional input).
    pub inputs: Vec<String>,
    /// Output value names.
    pub outputs: Vec<String>,
    /// Attributes.
    pub attributes: Vec<Attribute>,
}

impl NodeProto {
    /// The encoded message.
    pub fn encode(&self) -> Writer {
        let mut w = Writer::default();
        for i in &self.inputs {
            w.string(1, i);
        }
        for o in &self.outputs {
            w.string(2, o);
        }
        w.string(3, &self.name);
        w.string(4, &self.op_type);
        for a in &self.attributes {
            w.message(5, &a.encode());
        }
        w
    }
}

/// One dimension of a graph input or output.
#[derive(Debug, Clone, PartialEq)]
pub enum Dim {
    /// A fixed size.
    Fixed(usize),
    /// A symbolic size (`batch`).
    Param(String),
}

/// A graph input or output (`ValueInfoProto`) holding an f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueInfo {
    /// The value's name.
    pub name: String,
    /// Its shape.
    pub dims: Vec<Dim>,
}

impl ValueInfo {
    /// The encoded message: `name`, then `TypeProto { tensor_type { elem_type, shape } }`.
    pub fn encode(&self) -> Writer {
        let mut shape = Writer::default();
        for d in &self.dims {
            let mut dim = Writer::default();
            match d {
                Dim::Fixed(v) => dim.int(1, *v as i64),
                Dim::Param(p) => dim.string(2, p),
            }
            shape.message(1, &dim);
        }
        let mut tensor = Writer::default();
        tensor.int(1, dtype::FLOAT as i64);
        tensor.message(2, &shape);
        let mut ty = Writer::default();
        ty.message(1, &tensor);
        let mut w = Writer::default();
        w.string(1, &self.name);
        w.message(2, &ty);
        w
    }
}

/// The whole model: `ModelProto` around one `GraphProto`.
#[derive(Debug, Clone, Default)]
pub struct ModelProto {
    /// The graph's name.
    pub graph_name: String,
    /// Nodes in topological order.
    pub nodes: Vec<NodeProto>,
    /// Constant tensors.
    pub initializers: Vec<TensorProto>,
    /// Graph inputs.
    pub inputs: Vec<ValueInfo>,
    /// Graph outputs.
    pub outputs: Vec<ValueInfo>,
    /// The default domain's opset version.
    pub opset: i64,
    /// `metadata_props` key/value pairs.
    pub metadata: Vec<(String, String)>,
    /// A human-readable description.
    pub doc: String,
}

impl ModelProto {
    /// The serialized model file.
    pub fn encode(&self) -> Vec<u8> {
        let mut g = Writer::default();
        for n in &self.nodes {
            g.message(1, &n.encode());
        }
        g.string(2, &self.graph_name);
        for t in &self.initializers {
            g.message(5, &t.encode());
        }
        for i in &self.inputs {
            g.message(11, &i.encode());
        }
        for o in &self.outputs {
            g.message(12, &o.encode());
        }
        let mut m = Writer::default();
        m.int(1, IR_VERSION);
        m.string(2, "citrus");
        m.string(3, env!("CARGO_PKG_VERSION"));
        m.string(6, &self.doc);
        m.message(7, &g);
        let mut opset = Writer::default();
        opset.string(1, "");
        opset.int(2, self.opset);
        m.message(8, &opset);
        for (k, v) in &self.metadata {
            let mut e = Writer::default();
            e.string(1, k);
            e.string(2, v);
            m.message(14, &e);
        }
        m.into_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Byte-level checks against protobuf's encoding rules (varints, keys, lengths).
    #[test]
    fn encodes_protobuf_wire_format() {
        let mut w = Writer::default();
        w.int(1, 300);
        assert_eq!(w.clone().into_bytes(), vec![0x08, 0xac, 0x02]);
        let mut w = Writer::default();
        w.int(3, -1);
        let b = w.into_bytes();
        assert_eq!(b.len(), 11, "a negative int64 is a ten-byte varint");
        assert_eq!((b[0], b[10]), (0x18, 0x01));
        let mut w = Writer::default();
        w.string(2, "ab");
        w.float(2, 1.0);
        assert_eq!(
            w.into_bytes(),
            vec![0x12, 2, b'a', b'b', 0x15, 0, 0, 0x80, 0x3f]
        );
        // Field 20 needs a two-byte key.
        let a = Attribute {
            name: "k".into(),
            value: AttrValue::Ints(vec![3, 3]),
        };
        assert_eq!(
            a.encode().into_bytes(),
            vec![0x0a, 1, b'k', 0x40, 3, 0x40, 3, 0xa0, 0x01, 7]
        );
    }
}
