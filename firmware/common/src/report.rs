//! The one-line JSON report an image prints (`{"bench":"firmware",...}`), built without
//! allocation: fields are written straight to a `core::fmt::Write` sink.

use core::fmt::{self, Write};

/// Writes one JSON object field by field; [`Report::finish`] closes it and ends the line.
pub struct Report<'w, W: Write> {
    out: &'w mut W,
    first: bool,
}

impl<'w, W: Write> Report<'w, W> {
    /// Starts an object whose first field is `"bench": bench`.
    pub fn new(out: &'w mut W, bench: &str) -> Result<Self, fmt::Error> {
        out.write_str("{")?;
        let mut r = Self { out, first: true };
        r.str("bench", bench)?;
        Ok(r)
    }

    fn key(&mut self, key: &str) -> fmt::Result {
        if !self.first {
            self.out.write_str(",")?;
        }
        self.first = false;
        write!(self.out, "\"{key}\":")
    }

    /// A string field (the value must not need escaping: the images only print identifiers).
    pub fn str(&mut self, key: &str, value: &str) -> Result<&mut Self, fmt::Error> {
        self.key(key)?;
        write!(self.out, "\"{value}\"")?;
        Ok(self)
    }

    /// An integer field.
    pub fn int(&mut self, key: &str, value: impl Into<i64>) -> Result<&mut Self, fmt::Error> {
        self.key(key)?;
        write!(self.out, "{}", value.into())?;
        Ok(self)
    }

    /// A boolean field.
    pub fn bool(&mut self, key: &str, value: bool) -> Result<&mut Self, fmt::Error> {
        self.key(key)?;
        write!(self.out, "{value}")?;
        Ok(self)
    }

    /// A ratio `num / den` printed with 3 decimals (integer arithmetic; `null` if `den == 0`).
    pub fn ratio(&mut self, key: &str, num: u64, den: u64) -> Result<&mut Self, fmt::Error> {
        self.key(key)?;
        if den == 0 {
            return self.out.write_str("null").map(|_| self);
        }
        let milli = (num as u128 * 1000 + den as u128 / 2) / den as u128;
        write!(self.out, "{}.{:03}", milli / 1000, milli % 1000)?;
        Ok(self)
    }

    /// Closes the object and writes a newline.
    pub fn finish(self) -> fmt::Result {
        self.out.write_str("}\n")
    }
}
