//! The description of a flat parameter vector: which named tensor lives at which offset.

/// One named tensor inside a flat parameter vector.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamEntry {
    /// Dotted name, e.g. `actor.0.weight`, `actor.log_std`, `critic.2.bias`.
    pub name: String,
    /// Shape, row-major; a weight is `[out, in]` (PyTorch's `nn.Linear` convention).
    pub shape: Vec<usize>,
    /// Index of the tensor's first element in the flat vector.
    pub offset: usize,
}

impl ParamEntry {
    /// Number of elements (the product of the shape).
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index range of this tensor in the flat vector.
    pub fn range(&self) -> std::ops::Range<usize> {
        self.offset..self.offset + self.len()
    }
}

/// The ordered list of tensors that make up a flat parameter vector, without gaps.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct ParamLayout {
    entries: Vec<ParamEntry>,
}

impl ParamLayout {
    /// Appends a tensor after the last one and returns its offset.
    pub(crate) fn push(&mut self, name: String, shape: Vec<usize>) -> usize {
        let offset = self.len();
        self.entries.push(ParamEntry {
            name,
            shape,
            offset,
        });
        offset
    }

    /// The tensors in order.
    pub fn entries(&self) -> &[ParamEntry] {
        &self.entries
    }

    /// Looks a tensor up by name.
    pub fn get(&self, name: &str) -> Option<&ParamEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// Total number of parameters.
    pub fn len(&self) -> usize {
        self.entries.last().map_or(0, |e| e.offset + e.len())
    }

    /// Whether the layout holds no parameters.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}
