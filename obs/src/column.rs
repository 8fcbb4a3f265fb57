//! A column of fixed-width scalars as little-endian bytes, borrowed from wherever they lie: an
//! encoded message (unaligned, in the receive buffer) or a typed vector of the record.
//!
//! The wire layout stores each vector as its elements' little-endian bytes, so a received message's
//! columns can be read — validated, and copied into the replay once — where they arrived, without
//! decoding them into vectors first. Only little-endian hosts are supported (every target this
//! system runs on): there a typed slice *is* its wire bytes, and a copy is one `memcpy`.

use std::marker::PhantomData;

#[cfg(not(target_endian = "little"))]
compile_error!("obs::column reads the little-endian wire layout in place: build for a little-endian target");

/// A fixed-width scalar of the wire layout (any bit pattern is a value, as `bytemuck::Pod` says).
pub trait Scalar: bytemuck::Pod {
    /// Reads one value from exactly `size_of::<Self>()` little-endian bytes.
    fn from_le(bytes: &[u8]) -> Self;
}

macro_rules! scalar {
    ($($t:ty),*) => {$(
        impl Scalar for $t {
            #[inline]
            fn from_le(bytes: &[u8]) -> Self {
                <$t>::from_le_bytes(bytes.try_into().expect("one element's bytes"))
            }
        }
    )*};
}
scalar!(u8, u16, i16, u32, i32, u64, f32);

/// `len` values of `T` as their little-endian bytes, at any alignment.
#[derive(Debug)]
pub struct Le<'a, T> {
    bytes: &'a [u8],
    _t: PhantomData<T>,
}

impl<T> Clone for Le<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Le<'_, T> {}

impl<'a, T: Scalar> Le<'a, T> {
    /// The column whose elements are `bytes` (`None` unless their length is a whole number of elements).
    pub fn new(bytes: &'a [u8]) -> Option<Le<'a, T>> {
        bytes.len().is_multiple_of(size_of::<T>()).then_some(Le { bytes, _t: PhantomData })
    }

    /// A typed slice as a column (no copy: on a little-endian host its memory is the wire bytes).
    pub fn of(values: &'a [T]) -> Le<'a, T> {
        Le { bytes: bytemuck::cast_slice(values), _t: PhantomData }
    }

    /// Number of elements.
    pub fn len(&self) -> usize {
        self.bytes.len() / size_of::<T>()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }

    /// Element `i` (panics past the end, as a slice does).
    #[inline]
    pub fn get(&self, i: usize) -> T {
        let w = size_of::<T>();
        T::from_le(&self.bytes[i * w..(i + 1) * w])
    }

    /// The elements in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = T> + 'a {
        self.bytes.chunks_exact(size_of::<T>()).map(T::from_le)
    }

    /// The elements `range` as a column.
    pub fn slice(&self, range: std::ops::Range<usize>) -> Le<'a, T> {
        let w = size_of::<T>();
        Le { bytes: &self.bytes[range.start * w..range.end * w], _t: PhantomData }
    }

    /// The raw little-endian bytes.
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// Copies every element into `dst`, which must be as long (one `memcpy`).
    pub fn copy_to(&self, dst: &mut [T]) {
        bytemuck::cast_slice_mut::<T, u8>(dst).copy_from_slice(self.bytes);
    }

    /// The elements as a new vector.
    pub fn to_vec(&self) -> Vec<T> {
        let mut v = vec![T::zeroed(); self.len()];
        self.copy_to(&mut v);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_column_reads_unaligned_bytes_and_typed_slices_alike() {
        let values = [1.5f32, -2.0, f32::MAX];
        let mut wire = vec![0xAAu8]; // one byte in front: the elements are unaligned
        for v in values {
            wire.extend_from_slice(&v.to_le_bytes());
        }
        let col = Le::<f32>::new(&wire[1..]).unwrap();
        assert_eq!((col.len(), col.get(2)), (3, f32::MAX));
        assert_eq!(col.iter().collect::<Vec<_>>(), values);
        assert_eq!(col.to_vec(), values);
        assert_eq!(Le::of(&values).bytes(), &wire[1..]);
        assert_eq!(col.slice(1..3).to_vec(), &values[1..]);
        assert!(Le::<u64>::new(&wire[..7]).is_none());
        assert_eq!(Le::<i16>::new(&[0xFF, 0xFF, 2, 1]).unwrap().iter().collect::<Vec<_>>(), [-1, 0x0102]);
    }
}
