//! A small builder over the ONNX protobuf types (`tract_onnx::pb`, generated from
//! `onnx.proto` by prost): nodes with fresh output names, constant initialisers, and the
//! handful of operators the exported models use, written for the opsets 13 and later (where
//! `Slice`, `Unsqueeze` and `ReduceSum` take their axes as inputs).

use tract_onnx::pb;
use tract_onnx::pb::attribute_proto::AttributeType;
use tract_onnx::pb::tensor_proto::DataType;

/// The lowest opset the builder writes: the axes of `Unsqueeze` and `ReduceSum` are inputs.
pub const MIN_OPSET: i64 = 13;
/// The highest opset the builder has been checked with (ONNX Runtime and tract).
pub const MAX_OPSET: i64 = 21;
/// The first opset with `LayerNormalization`; below it, layer norm is written out.
pub const LAYER_NORM_OPSET: i64 = 17;

/// A graph under construction: its nodes in order and its constants.
#[derive(Debug)]
pub struct Graph {
    pub opset: i64,
    /// Whether the input side (representation conversions) computes in double, as the
    /// workbench does, or in float: the type of the `f*` constants.
    pub double: bool,
    pub nodes: Vec<pb::NodeProto>,
    pub initializers: Vec<pb::TensorProto>,
    next: usize,
}

/// A named attribute of one node.
pub fn attr_int(name: &str, i: i64) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::Int as i32,
        i,
        ..Default::default()
    }
}

pub fn attr_ints(name: &str, ints: &[i64]) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::Ints as i32,
        ints: ints.to_vec(),
        ..Default::default()
    }
}

pub fn attr_float(name: &str, f: f32) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::Float as i32,
        f,
        ..Default::default()
    }
}

pub fn attr_string(name: &str, s: &str) -> pb::AttributeProto {
    pb::AttributeProto {
        name: name.into(),
        r#type: AttributeType::String as i32,
        s: s.as_bytes().to_vec(),
        ..Default::default()
    }
}

/// A tensor's type (float or double) with a symbolic first dimension `batch` and fixed others.
pub fn tensor_type(double: bool, batch: &str, rest: &[i64]) -> pb::TypeProto {
    use pb::tensor_shape_proto::{Dimension, dimension::Value};
    let mut dim = vec![Dimension {
        denotation: String::new(),
        value: Some(Value::DimParam(batch.into())),
    }];
    dim.extend(rest.iter().map(|d| Dimension {
        denotation: String::new(),
        value: Some(Value::DimValue(*d)),
    }));
    pb::TypeProto {
        denotation: String::new(),
        value: Some(pb::type_proto::Value::TensorType(pb::type_proto::Tensor {
            elem_type: if double {
                DataType::Double as i32
            } else {
                DataType::Float as i32
            },
            shape: Some(pb::TensorShapeProto { dim }),
        })),
    }
}

impl Graph {
    pub fn new(opset: i64, double: bool) -> Graph {
        Graph {
            opset,
            double,
            nodes: Vec::new(),
            initializers: Vec::new(),
            next: 0,
        }
    }

    fn fresh(&mut self, hint: &str) -> String {
        self.next += 1;
        format!("{hint}_{}", self.next)
    }

    /// A float constant of shape `dims` (row-major `data`).
    pub fn constant(&mut self, hint: &str, dims: &[usize], data: Vec<f32>) -> String {
        assert_eq!(
            dims.iter().product::<usize>(),
            data.len(),
            "constant {hint}: {dims:?} for {} numbers",
            data.len()
        );
        let name = self.fresh(hint);
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|d| *d as i64).collect(),
            data_type: DataType::Float as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// A scalar float constant (broadcasts against anything).
    pub fn scalar(&mut self, hint: &str, v: f32) -> String {
        self.constant(hint, &[], vec![v])
    }

    /// A constant of the input side's type ([`Graph::double`]).
    pub fn fconstant(&mut self, hint: &str, dims: &[usize], data: Vec<f64>) -> String {
        if !self.double {
            return self.constant(hint, dims, data.iter().map(|v| *v as f32).collect());
        }
        assert_eq!(dims.iter().product::<usize>(), data.len());
        let name = self.fresh(hint);
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|d| *d as i64).collect(),
            data_type: DataType::Double as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// A scalar of the input side's type.
    pub fn fscalar(&mut self, hint: &str, v: f64) -> String {
        self.fconstant(hint, &[], vec![v])
    }

    /// `x * c` on the input side.
    pub fn fmul_scalar(&mut self, x: &str, c: f64) -> String {
        let c = self.fscalar("c", c);
        self.mul(x, &c)
    }

    /// `x` as float (the identity where the input side is float already).
    pub fn to_float(&mut self, x: &str) -> String {
        if !self.double {
            return x.to_string();
        }
        self.op("Cast", &[x], vec![attr_int("to", DataType::Float as i64)])
    }

    /// A float `x` in the input side's type.
    pub fn from_float(&mut self, x: &str) -> String {
        if !self.double {
            return x.to_string();
        }
        self.op("Cast", &[x], vec![attr_int("to", DataType::Double as i64)])
    }

    /// An int64 constant (shapes, axes, slice bounds).
    pub fn ints(&mut self, hint: &str, data: &[i64]) -> String {
        let name = self.fresh(hint);
        self.initializers.push(pb::TensorProto {
            name: name.clone(),
            dims: vec![data.len() as i64],
            data_type: DataType::Int64 as i32,
            raw_data: data.iter().flat_map(|v| v.to_le_bytes()).collect(),
            ..Default::default()
        });
        name
    }

    /// A node with `outputs` fresh outputs.
    pub fn op_n(
        &mut self,
        op: &str,
        inputs: &[&str],
        attributes: Vec<pb::AttributeProto>,
        outputs: usize,
    ) -> Vec<String> {
        let hint = op.to_ascii_lowercase();
        let out: Vec<String> = (0..outputs).map(|_| self.fresh(&hint)).collect();
        let name = format!("{hint}_node_{}", self.nodes.len());
        self.nodes.push(pb::NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: out.clone(),
            name,
            op_type: op.into(),
            attribute: attributes,
            ..Default::default()
        });
        out
    }

    /// A node with one output.
    pub fn op(&mut self, op: &str, inputs: &[&str], attributes: Vec<pb::AttributeProto>) -> String {
        self.op_n(op, inputs, attributes, 1).remove(0)
    }

    pub fn add(&mut self, a: &str, b: &str) -> String {
        self.op("Add", &[a, b], vec![])
    }

    pub fn sub(&mut self, a: &str, b: &str) -> String {
        self.op("Sub", &[a, b], vec![])
    }

    pub fn mul(&mut self, a: &str, b: &str) -> String {
        self.op("Mul", &[a, b], vec![])
    }

    pub fn div(&mut self, a: &str, b: &str) -> String {
        self.op("Div", &[a, b], vec![])
    }

    pub fn matmul(&mut self, a: &str, b: &str) -> String {
        self.op("MatMul", &[a, b], vec![])
    }

    pub fn unary(&mut self, op: &str, x: &str) -> String {
        self.op(op, &[x], vec![])
    }

    /// `x * c` for a scalar constant `c`.
    pub fn mul_scalar(&mut self, x: &str, c: f32) -> String {
        let c = self.scalar("c", c);
        self.mul(x, &c)
    }

    /// `where(cond, a, b)`, elementwise with broadcasting.
    pub fn select(&mut self, cond: &str, a: &str, b: &str) -> String {
        self.op("Where", &[cond, a, b], vec![])
    }

    /// Columns `start..end` of axis `axis`.
    pub fn slice(&mut self, x: &str, axis: i64, start: i64, end: i64) -> String {
        let (s, e, a) = (
            self.ints("start", &[start]),
            self.ints("end", &[end]),
            self.ints("axis", &[axis]),
        );
        self.op("Slice", &[x, &s, &e, &a], vec![])
    }

    pub fn concat(&mut self, xs: &[&str], axis: i64) -> String {
        self.op("Concat", xs, vec![attr_int("axis", axis)])
    }

    /// `Reshape` to `shape` (0 keeps that dimension, -1 is inferred).
    pub fn reshape(&mut self, x: &str, shape: &[i64]) -> String {
        let s = self.ints("shape", shape);
        self.op("Reshape", &[x, &s], vec![])
    }

    pub fn transpose(&mut self, x: &str, perm: &[i64]) -> String {
        self.op("Transpose", &[x], vec![attr_ints("perm", perm)])
    }

    pub fn unsqueeze(&mut self, x: &str, axis: i64) -> String {
        let a = self.ints("axes", &[axis]);
        self.op("Unsqueeze", &[x, &a], vec![])
    }

    /// The sum over `axis`, kept as a dimension of 1.
    pub fn sum_keep(&mut self, x: &str, axis: i64) -> String {
        let a = self.ints("axes", &[axis]);
        self.op("ReduceSum", &[x, &a], vec![attr_int("keepdims", 1)])
    }

    /// The mean over the last axis, kept as a dimension of 1.
    fn mean_last(&mut self, x: &str) -> String {
        if self.opset >= 18 {
            let a = self.ints("axes", &[-1]);
            self.op("ReduceMean", &[x, &a], vec![attr_int("keepdims", 1)])
        } else {
            self.op(
                "ReduceMean",
                &[x],
                vec![attr_ints("axes", &[-1]), attr_int("keepdims", 1)],
            )
        }
    }

    /// `x W + b` over the last axis (`kernel` is `[fan_in, fan_out]`).
    pub fn dense(&mut self, x: &str, kernel: (&[usize], Vec<f32>), bias: Vec<f32>) -> String {
        let w = self.constant("kernel", kernel.0, kernel.1);
        let b = self.constant("bias", &[bias.len()], bias);
        let y = self.matmul(x, &w);
        self.add(&y, &b)
    }

    /// Layer normalisation over the last axis: `LayerNormalization` from opset 17, written
    /// out from mean and (biased) variance below it.
    pub fn layer_norm(&mut self, x: &str, gamma: Vec<f32>, beta: Vec<f32>, eps: f32) -> String {
        let d = gamma.len();
        let g = self.constant("gamma", &[d], gamma);
        let b = self.constant("beta", &[d], beta);
        if self.opset >= LAYER_NORM_OPSET {
            return self.op(
                "LayerNormalization",
                &[x, &g, &b],
                vec![attr_int("axis", -1), attr_float("epsilon", eps)],
            );
        }
        let mean = self.mean_last(x);
        let xc = self.sub(x, &mean);
        let sq = self.mul(&xc, &xc);
        let var = self.mean_last(&sq);
        let e = self.scalar("eps", eps);
        let ve = self.add(&var, &e);
        let sd = self.unary("Sqrt", &ve);
        let xn = self.div(&xc, &sd);
        let y = self.mul(&xn, &g);
        self.add(&y, &b)
    }
}
