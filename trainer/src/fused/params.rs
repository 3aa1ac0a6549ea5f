//! One flat `f32` buffer for all parameters of a network, with named views.
//!
//! A [`Layout`] lists tensors by name (the tch learner's names: `agent.lop_e1.weight`,
//! `mixer.hyper_w1_0.bias`, ...), their shapes and their offsets in the buffer. Networks hold
//! [`Pid`]s (indices into the layout) and read their weights as slices of the buffer; the
//! gradient, both Adam moments and the target network are buffers of the same layout, so
//! clipping, Adam and target updates are loops over one slice.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A parameter's index in its [`Layout`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pid(pub usize);

/// How a parameter starts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Init {
    /// Uniform in `[-k, k]` (PyTorch's `nn.Linear` and `GRUCell` rule with its `k`).
    Uniform(f64),
    /// Every element this value.
    Const(f64),
}

/// One named tensor of a layout.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Full name, e.g. `agent.gru.w_ih`.
    pub name: String,
    /// Shape (row-major).
    pub shape: Vec<usize>,
    /// First element in the flat buffer.
    pub offset: usize,
    /// Element count.
    pub len: usize,
    /// Initialisation.
    pub init: Init,
}

/// The names, shapes and offsets of a network's parameters.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Layout {
    entries: Vec<Entry>,
    total: usize,
}

impl Layout {
    /// An empty layout.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a tensor; panics on a repeated name (a programming error).
    pub fn add(&mut self, name: &str, shape: &[usize], init: Init) -> Pid {
        assert!(
            self.entries.iter().all(|e| e.name != name),
            "parameter {name} added twice"
        );
        let len = shape.iter().product();
        self.entries.push(Entry {
            name: name.to_string(),
            shape: shape.to_vec(),
            offset: self.total,
            len,
            init,
        });
        self.total += len;
        Pid(self.entries.len() - 1)
    }

    /// Total elements.
    pub fn total(&self) -> usize {
        self.total
    }

    /// The entries in buffer order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// The entry of `id`.
    pub fn entry(&self, id: Pid) -> &Entry {
        &self.entries[id.0]
    }

    /// The entry named `name`.
    pub fn find(&self, name: &str) -> Option<&Entry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// The element range of `id`.
    pub fn range(&self, id: Pid) -> std::ops::Range<usize> {
        let e = &self.entries[id.0];
        e.offset..e.offset + e.len
    }

    /// A fresh buffer initialised per each entry's [`Init`], drawing from `rng` in buffer order.
    pub fn init(&self, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let mut v = vec![0f32; self.total];
        for e in &self.entries {
            let dst = &mut v[e.offset..e.offset + e.len];
            match e.init {
                Init::Uniform(k) => {
                    let k = k as f32;
                    for x in dst {
                        *x = rng.random_range(-k..=k);
                    }
                }
                Init::Const(c) => dst.fill(c as f32),
            }
        }
        v
    }
}

/// Read access to the parameters of a layout.
#[derive(Clone, Copy, Debug)]
pub struct View<'a> {
    /// The layout.
    pub layout: &'a Layout,
    /// The flat buffer.
    pub data: &'a [f32],
}

impl<'a> View<'a> {
    /// The elements of `id`.
    pub fn get(&self, id: Pid) -> &'a [f32] {
        &self.data[self.layout.range(id)]
    }
}

/// The elements of `id` in a mutable buffer of `layout`.
pub fn slice_mut<'a>(layout: &Layout, buf: &'a mut [f32], id: Pid) -> &'a mut [f32] {
    &mut buf[layout.range(id)]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn offsets_are_contiguous_and_init_is_seeded() {
        let mut l = Layout::new();
        let a = l.add("a.weight", &[3, 2], Init::Uniform(0.5));
        let b = l.add("a.bias", &[3], Init::Const(0.25));
        assert_eq!(l.range(a), 0..6);
        assert_eq!(l.range(b), 6..9);
        assert_eq!(l.total(), 9);
        let x = l.init(&mut ChaCha8Rng::seed_from_u64(4));
        let y = l.init(&mut ChaCha8Rng::seed_from_u64(4));
        assert_eq!(x, y);
        assert!(x[..6].iter().all(|v| v.abs() <= 0.5));
        assert!(x[6..].iter().all(|&v| v == 0.25));
        assert_eq!(l.find("a.bias").map(|e| e.offset), Some(6));
    }

    #[test]
    #[should_panic(expected = "added twice")]
    fn a_repeated_name_is_a_bug() {
        let mut l = Layout::new();
        l.add("x", &[1], Init::Const(0.0));
        l.add("x", &[1], Init::Const(0.0));
    }
}
