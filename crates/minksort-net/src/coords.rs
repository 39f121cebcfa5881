//! Integer voxel coordinates and their hash table.
//!
//! Coordinates are in units of the input voxel, as MinkowskiEngine: a tensor at tensor stride
//! `s` only holds coordinates that are multiples of `s`. The table maps a coordinate to its row;
//! lookups only, so no result ever depends on hash-map iteration order.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A voxel coordinate (x, y, z).
pub type Coord = [i32; 3];

/// Largest |coordinate| accepted: keeps the 21-bit packing exact.
pub const COORD_LIMIT: i32 = 1 << 19;

/// A multiply-xorshift hasher for packed coordinates (std's SipHash is 3x slower here and
/// we need no protection against adversarial keys).
#[derive(Default)]
pub struct CoordHasher(u64);

impl Hasher for CoordHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    fn write_u64(&mut self, x: u64) {
        let z = (self.0 ^ x).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        self.0 = z ^ (z >> 29);
    }
}

#[inline]
pub fn pack(c: Coord) -> u64 {
    let m = (1u64 << 21) - 1;
    ((c[0] as i64 as u64) & m)
        | (((c[1] as i64 as u64) & m) << 21)
        | (((c[2] as i64 as u64) & m) << 42)
}

/// Coordinate -> row index.
#[derive(Default)]
pub struct CoordTable {
    map: HashMap<u64, u32, BuildHasherDefault<CoordHasher>>,
}

impl CoordTable {
    pub fn with_capacity(n: usize) -> Self {
        Self {
            map: HashMap::with_capacity_and_hasher(n, Default::default()),
        }
    }
    /// Builds the table of `coords` (which must be unique).
    pub fn from_coords(coords: &[Coord]) -> Self {
        let mut t = Self::with_capacity(coords.len());
        for (i, &c) in coords.iter().enumerate() {
            t.map.insert(pack(c), i as u32);
        }
        t
    }
    #[inline]
    pub fn get(&self, c: Coord) -> Option<u32> {
        self.map.get(&pack(c)).copied()
    }
    /// Inserts if absent; returns the row and whether it is new.
    #[inline]
    pub fn insert_next(&mut self, c: Coord) -> (u32, bool) {
        let n = self.map.len() as u32;
        match self.map.entry(pack(c)) {
            std::collections::hash_map::Entry::Occupied(e) => (*e.get(), false),
            std::collections::hash_map::Entry::Vacant(e) => {
                e.insert(n);
                (n, true)
            }
        }
    }
    pub fn len(&self) -> usize {
        self.map.len()
    }
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_injective_on_negative_and_positive_coordinates() {
        let cs = [
            [0, 0, 0],
            [-1, 0, 0],
            [0, -1, 0],
            [0, 0, -1],
            [1, 2, 3],
            [-3, -2, -1],
            [COORD_LIMIT - 1, -COORD_LIMIT, 5],
        ];
        let t = CoordTable::from_coords(&cs);
        for (i, c) in cs.iter().enumerate() {
            assert_eq!(t.get(*c), Some(i as u32));
        }
        assert_eq!(t.get([2, 2, 2]), None);
        assert_eq!((t.len(), t.is_empty()), (cs.len(), false));
        let mut t = CoordTable::with_capacity(4);
        assert!(t.is_empty());
        assert_eq!(t.len(), 0);
        assert_eq!(t.insert_next([1, 1, 1]), (0, true));
        assert_eq!(t.insert_next([1, 1, 1]), (0, false));
        assert_eq!(t.len(), 1);
    }
}
