//! Data files shared by `fw-gen` (writer, host) and the images (reader, target). All integers
//! little-endian; readers never panic on malformed bytes (they return `None`).
//!
//! `dot.bin` (dot-product vectors):
//! `b"CDOT"`, `u32` case count, then per case `u16 len`, `len` bytes of `a`, `len` bytes of
//! `b`, `i32` expected `dot_i8_portable(a, b)` computed on the host.

/// Magic of `dot.bin`.
pub const DOT_MAGIC: [u8; 4] = *b"CDOT";

/// A bounds-checked little-endian reader over a byte slice.
#[derive(Clone, Debug)]
pub struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    /// Reads from the start of `bytes`.
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes }
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.bytes.len()
    }

    /// The next `n` bytes.
    pub fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if n > self.bytes.len() {
            return None;
        }
        let (head, tail) = self.bytes.split_at(n);
        self.bytes = tail;
        Some(head)
    }

    /// The next `N` bytes as an array.
    pub fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        self.take(N)?.try_into().ok()
    }

    /// Next byte.
    pub fn u8(&mut self) -> Option<u8> {
        Some(self.array::<1>()?[0])
    }

    /// Next `u16`.
    pub fn u16(&mut self) -> Option<u16> {
        Some(u16::from_le_bytes(self.array()?))
    }

    /// Next `u32`.
    pub fn u32(&mut self) -> Option<u32> {
        Some(u32::from_le_bytes(self.array()?))
    }

    /// Next `i32`.
    pub fn i32(&mut self) -> Option<i32> {
        Some(i32::from_le_bytes(self.array()?))
    }

    /// Next `f32`.
    pub fn f32(&mut self) -> Option<f32> {
        Some(f32::from_le_bytes(self.array()?))
    }

    /// The next `n` bytes reinterpreted as `i8`.
    pub fn i8s(&mut self, n: usize) -> Option<&'a [i8]> {
        Some(as_i8(self.take(n)?))
    }
}

/// Reinterprets bytes as `i8`.
pub fn as_i8(b: &[u8]) -> &[i8] {
    // SAFETY: `u8` and `i8` have identical size, alignment and validity (every bit pattern is
    // valid for both), so a `[u8]` of length n is a valid `[i8]` of length n with the same
    // lifetime.
    unsafe { core::slice::from_raw_parts(b.as_ptr().cast::<i8>(), b.len()) }
}

/// One dot-product case of `dot.bin`.
#[derive(Clone, Copy, Debug)]
pub struct DotCase<'a> {
    /// First operand.
    pub a: &'a [i8],
    /// Second operand (same length).
    pub b: &'a [i8],
    /// `dot_i8_portable(a, b)` on the host.
    pub expected: i32,
}

/// Iterator over the cases of a `dot.bin` file; yields `Err(())` once on malformed bytes.
#[derive(Clone, Debug)]
pub struct DotCases<'a> {
    r: Reader<'a>,
    left: u32,
}

/// Opens a `dot.bin` file: `None` if the magic or count is missing.
pub fn dot_cases(bytes: &[u8]) -> Option<DotCases<'_>> {
    let mut r = Reader::new(bytes);
    if r.array::<4>()? != DOT_MAGIC {
        return None;
    }
    let left = r.u32()?;
    Some(DotCases { r, left })
}

impl<'a> DotCases<'a> {
    /// Cases not yet read.
    pub fn left(&self) -> u32 {
        self.left
    }
}

impl<'a> Iterator for DotCases<'a> {
    type Item = Result<DotCase<'a>, ()>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        let case = (|| {
            let len = self.r.u16()? as usize;
            let a = self.r.i8s(len)?;
            let b = self.r.i8s(len)?;
            let expected = self.r.i32()?;
            Some(DotCase { a, b, expected })
        })();
        if case.is_none() {
            self.left = 0;
        }
        Some(case.ok_or(()))
    }
}

/// Magic of `episode.bin`.
pub const EPISODE_MAGIC: [u8; 4] = *b"CEPI";

/// `episode.bin` (recorded agent inputs and golden outputs):
/// `b"CEPI"`, `u16` records, `u16` steps per record, `u16 obs_dim`, `u16 n_actions`,
/// `u16 ego_dim`, `u16 msg_bytes`; then per record: `u8` agent index, `ego_dim` x `f32` initial
/// ego state, then per step: `obs_dim` x `f32` observation, `n_actions` x `u8` available (0/1),
/// `u8` inbox length, per message `u8` sender, `u8` age, `msg_bytes` payload bytes; then the
/// golden output: `u8` action, `msg_bytes` payload bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EpisodeHeader {
    /// Recorded agents (one agent episode each).
    pub records: u16,
    /// Steps per record.
    pub steps: u16,
    /// Observation length.
    pub obs_dim: u16,
    /// Number of actions.
    pub n_actions: u16,
    /// Egocentric state length.
    pub ego_dim: u16,
    /// Payload bytes.
    pub msg_bytes: u16,
}

impl EpisodeHeader {
    /// Reads the magic and header.
    pub fn read(r: &mut Reader<'_>) -> Option<Self> {
        if r.array::<4>()? != EPISODE_MAGIC {
            return None;
        }
        Some(Self {
            records: r.u16()?,
            steps: r.u16()?,
            obs_dim: r.u16()?,
            n_actions: r.u16()?,
            ego_dim: r.u16()?,
            msg_bytes: r.u16()?,
        })
    }

    /// Writes the magic and header.
    pub fn write(&self, out: &mut impl Extend<u8>) {
        out.extend(EPISODE_MAGIC);
        for v in [
            self.records,
            self.steps,
            self.obs_dim,
            self.n_actions,
            self.ego_dim,
            self.msg_bytes,
        ] {
            out.extend(v.to_le_bytes());
        }
    }
}
