//! ONNX export of the policy mean, without protoc: the few ONNX protobuf messages
//! needed, declared with `prost` derive and the field numbers of `onnx.proto`.
//!
//! Graph: `obs [N, 509]` -> Sub(mean) -> Div(std + eps) (the frozen empirical
//! normaliser) -> (Gemm transB=1 -> Elu) x hidden -> Gemm -> `actions [N, 12]`.
//! Opset 17, IR version 8, float32 raw initialisers, dynamic batch dimension.

use prost::Message;

use crate::nn::Mlp;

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
pub struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    #[prost(string, tag = "8")]
    pub name: String,
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(float, tag = "2")]
    pub f: f32,
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// AttributeType: FLOAT = 1, INT = 2.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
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
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Dimension {
    #[prost(oneof = "DimensionValue", tags = "1, 2")]
    pub value: Option<DimensionValue>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum DimensionValue {
    #[prost(int64, tag = "1")]
    DimValue(i64),
    #[prost(string, tag = "2")]
    DimParam(String),
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<Dimension>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    #[prost(string, tag = "1")]
    pub name: String,
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    pub name: String,
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    #[prost(string, tag = "2")]
    pub producer_name: String,
    #[prost(string, tag = "3")]
    pub producer_version: String,
    #[prost(string, tag = "6")]
    pub doc_string: String,
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

const FLOAT: i32 = 1;
const ATTR_FLOAT: i32 = 1;
const ATTR_INT: i32 = 2;

fn tensor(name: &str, dims: &[usize], data: &[f32]) -> TensorProto {
    TensorProto {
        dims: dims.iter().map(|&d| d as i64).collect(),
        data_type: FLOAT,
        name: name.into(),
        raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
    }
}

fn value_info(name: &str, width: usize) -> ValueInfoProto {
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        Dimension { value: Some(DimensionValue::DimParam("N".into())) },
                        Dimension { value: Some(DimensionValue::DimValue(width as i64)) },
                    ],
                }),
            }),
        }),
    }
}

fn node(op: &str, name: &str, inputs: &[&str], output: &str, attrs: Vec<AttributeProto>) -> NodeProto {
    NodeProto {
        input: inputs.iter().map(|s| s.to_string()).collect(),
        output: vec![output.into()],
        name: name.into(),
        op_type: op.into(),
        attribute: attrs,
    }
}

/// Serialise the actor mean with the normaliser `(x - offset) / divisor` in front.
pub fn export_actor(
    actor: &Mlp<f32>,
    offset: &[f32],
    divisor: &[f32],
    input_name: &str,
    output_name: &str,
    metadata: &[(String, String)],
) -> Vec<u8> {
    let doc = "ANYmal-D locomotion policy: obs [N, 509] -> actions [N, 12] (normalisation baked in)";
    export_mlp(actor, offset, divisor, input_name, output_name, Head::Linear, doc, metadata)
}

/// What follows an MLP's last layer in the graph.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Head {
    /// The last layer's output as it is (a policy's action mean).
    Linear,
    /// Softmax over the last layer's outputs (a classifier's probabilities).
    Softmax,
}

/// Serialise an MLP (ELU hidden layers) with the normaliser `(x - offset) / divisor` in
/// front and `head` behind it.
#[allow(clippy::too_many_arguments)]
pub fn export_mlp(
    actor: &Mlp<f32>,
    offset: &[f32],
    divisor: &[f32],
    input_name: &str,
    output_name: &str,
    head: Head,
    doc: &str,
    metadata: &[(String, String)],
) -> Vec<u8> {
    let d_in = actor.dims[0];
    assert_eq!(offset.len(), d_in);
    assert_eq!(divisor.len(), d_in);
    let mut nodes = vec![
        node("Sub", "normalize_sub", &[input_name, "obs_mean"], "obs_centered", vec![]),
        node("Div", "normalize_div", &["obs_centered", "obs_std"], "h0", vec![]),
    ];
    let mut init = vec![tensor("obs_mean", &[d_in], offset), tensor("obs_std", &[d_in], divisor)];
    let layers = actor.layers();
    for l in 0..layers {
        let (w, b) = actor.layer(l);
        let (din, dout) = (actor.dims[l], actor.dims[l + 1]);
        let (wn, bn) = (format!("actor.{l}.weight"), format!("actor.{l}.bias"));
        init.push(tensor(&wn, &[dout, din], w));
        init.push(tensor(&bn, &[dout], b));
        let input = format!("h{l}");
        let last = l + 1 == layers;
        let gemm_out = match (last, head) {
            (true, Head::Linear) => output_name.to_string(),
            (true, Head::Softmax) => "logits".to_string(),
            _ => format!("z{l}"),
        };
        let trans_b = AttributeProto { name: "transB".into(), i: 1, r#type: ATTR_INT, ..Default::default() };
        nodes.push(node("Gemm", &format!("gemm{l}"), &[&input, &wn, &bn], &gemm_out, vec![trans_b]));
        if !last {
            let alpha = AttributeProto { name: "alpha".into(), f: 1.0, r#type: ATTR_FLOAT, ..Default::default() };
            nodes.push(node("Elu", &format!("elu{l}"), &[&gemm_out], &format!("h{}", l + 1), vec![alpha]));
        }
    }
    if head == Head::Softmax {
        let axis = AttributeProto { name: "axis".into(), i: -1, r#type: ATTR_INT, ..Default::default() };
        nodes.push(node("Softmax", "softmax", &["logits"], output_name, vec![axis]));
    }
    let model = ModelProto {
        ir_version: 8,
        producer_name: "loco-train".into(),
        producer_version: env!("CARGO_PKG_VERSION").into(),
        doc_string: doc.into(),
        graph: Some(GraphProto {
            node: nodes,
            name: "policy".into(),
            initializer: init,
            input: vec![value_info(input_name, d_in)],
            output: vec![value_info(output_name, *actor.dims.last().unwrap())],
        }),
        opset_import: vec![OperatorSetIdProto { domain: String::new(), version: 17 }],
        metadata_props: metadata.iter().map(|(k, v)| StringStringEntryProto { key: k.clone(), value: v.clone() }).collect(),
    };
    model.encode_to_vec()
}
