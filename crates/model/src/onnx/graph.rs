//! A small ONNX graph builder: nodes get unique names from a module-path scope
//! (`net.neck.spp.pre.0/Conv`), values are strings, constants become initializers (scalars
//! shared).

use std::collections::HashMap;

use super::proto::{AttrValue, Attribute, NodeProto, TensorProto};

/// An attribute from a name and a value.
pub fn attr(name: &str, value: AttrValue) -> Attribute {
    Attribute {
        name: name.to_string(),
        value,
    }
}

/// An `INTS` attribute.
pub fn ints(name: &str, v: &[usize]) -> Attribute {
    attr(name, AttrValue::Ints(v.iter().map(|&x| x as i64).collect()))
}

/// An `INT` attribute.
pub fn int(name: &str, v: i64) -> Attribute {
    attr(name, AttrValue::Int(v))
}

/// A `FLOAT` attribute.
pub fn float(name: &str, v: f32) -> Attribute {
    attr(name, AttrValue::Float(v))
}

/// A `STRING` attribute.
pub fn string(name: &str, v: &str) -> Attribute {
    attr(name, AttrValue::String(v.to_string()))
}

/// The graph being built.
#[derive(Debug, Default)]
pub struct Graph {
    /// Nodes in the order added (which is topological: inputs exist before use).
    pub nodes: Vec<NodeProto>,
    /// Constants.
    pub initializers: Vec<TensorProto>,
    scope: Vec<String>,
    used: HashMap<String, usize>,
    scalars: HashMap<u32, String>,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Runs `f` with `name` appended to the scope (so its nodes are named after the module).
    pub fn scoped<T>(&mut self, name: &str, f: impl FnOnce(&mut Self) -> T) -> T {
        self.scope.push(name.to_string());
        let out = f(self);
        self.scope.pop();
        out
    }

    /// A name unique in the graph: `scope/base`, then `scope/base_1`, ...
    fn unique(&mut self, base: &str) -> String {
        let full = if self.scope.is_empty() {
            base.to_string()
        } else {
            format!("{}/{base}", self.scope.join("."))
        };
        let n = self.used.entry(full.clone()).or_insert(0);
        *n += 1;
        if *n == 1 {
            full
        } else {
            format!("{full}_{}", *n - 1)
        }
    }

    /// Adds a node with one output; returns the output's name.
    pub fn op(&mut self, op: &str, inputs: &[&str], attributes: Vec<Attribute>) -> String {
        self.op_n(op, inputs, 1, attributes).remove(0)
    }

    /// Adds a node with `n` outputs; returns their names.
    pub fn op_n(
        &mut self,
        op: &str,
        inputs: &[&str],
        n: usize,
        attributes: Vec<Attribute>,
    ) -> Vec<String> {
        let name = self.unique(op);
        let outputs: Vec<String> = if n == 1 {
            vec![name.clone()]
        } else {
            (0..n).map(|i| format!("{name}:{i}")).collect()
        };
        self.nodes.push(NodeProto {
            name,
            op_type: op.to_string(),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.clone(),
            attributes,
        });
        outputs
    }

    /// Adds an f32 constant; returns its name.
    pub fn f32s(&mut self, base: &str, dims: &[usize], values: &[f32]) -> String {
        let name = self.unique(base);
        self.initializers
            .push(TensorProto::f32(&name, dims, values));
        name
    }

    /// Adds an i64 constant; returns its name.
    pub fn i64s(&mut self, base: &str, dims: &[usize], values: &[i64]) -> String {
        let name = self.unique(base);
        self.initializers
            .push(TensorProto::i64(&name, dims, values));
        name
    }

    /// A shared f32 scalar constant (one initializer per distinct value).
    pub fn scalar(&mut self, v: f32) -> String {
        if let Some(n) = self.scalars.get(&v.to_bits()) {
            return n.clone();
        }
        let name = format!("const_{}", self.scalars.len());
        self.initializers.push(TensorProto::f32(&name, &[], &[v]));
        self.scalars.insert(v.to_bits(), name.clone());
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_scoped_and_unique() {
        let mut g = Graph::new();
        let a = g.scoped("neck", |g| {
            g.scoped("spp", |g| g.op("Relu", &["x"], vec![]))
        });
        let b = g.scoped("neck", |g| g.scoped("spp", |g| g.op("Relu", &[&a], vec![])));
        assert_eq!(
            (a.as_str(), b.as_str()),
            ("neck.spp/Relu", "neck.spp/Relu_1")
        );
        let outs = g.op_n("Split", &[&b], 3, vec![]);
        assert_eq!(outs, ["Split:0", "Split:1", "Split:2"]);
        assert_eq!(g.scalar(2.0), g.scalar(2.0));
        assert_ne!(g.scalar(2.0), g.scalar(0.5));
        assert_eq!(g.initializers.len(), 2);
    }
}
