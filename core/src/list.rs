//! [`List`]: up to `N` values held inline, for the few short lists the forward engine needs
//! (conv widths, pool positions, layer tables, arena regions), so a model can be loaded and
//! planned without allocating (the C ABI and the boards load models that way).

use core::fmt;
use core::ops::{Deref, DerefMut};

/// Up to `N` values inline; derefs to the slice of the ones held.
#[derive(Clone, Copy)]
pub struct List<T: Copy + Default, const N: usize> {
    len: usize,
    items: [T; N],
}

impl<T: Copy + Default, const N: usize> List<T, N> {
    /// Room for `N` values.
    pub const CAPACITY: usize = N;

    /// An empty list.
    pub fn new() -> Self {
        List { len: 0, items: [T::default(); N] }
    }

    /// Appends `v`; false (and nothing changes) when the list is full.
    #[must_use]
    pub fn push(&mut self, v: T) -> bool {
        if self.len == N {
            return false;
        }
        self.items[self.len] = v;
        self.len += 1;
        true
    }

    /// A copy of `values`, or None when there are more than `N`.
    pub fn from_slice(values: &[T]) -> Option<Self> {
        let mut l = Self::new();
        for &v in values {
            if !l.push(v) {
                return None;
            }
        }
        Some(l)
    }

    /// For literals known to fit (presets, tests): panics when `values` has more than `N`.
    pub fn of(values: &[T]) -> Self {
        Self::from_slice(values).unwrap_or_else(|| panic!("{} values do not fit a List of {N}", values.len()))
    }
}

impl<T: Copy + Default, const N: usize> Default for List<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy + Default, const N: usize> Deref for List<T, N> {
    type Target = [T];
    fn deref(&self) -> &[T] {
        &self.items[..self.len]
    }
}

impl<T: Copy + Default, const N: usize> DerefMut for List<T, N> {
    fn deref_mut(&mut self) -> &mut [T] {
        &mut self.items[..self.len]
    }
}

impl<T: Copy + Default + fmt::Debug, const N: usize> fmt::Debug for List<T, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.iter()).finish()
    }
}

impl<T: Copy + Default + PartialEq, const N: usize> PartialEq for List<T, N> {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl<T: Copy + Default + Eq, const N: usize> Eq for List<T, N> {}

impl<'l, T: Copy + Default, const N: usize> IntoIterator for &'l List<T, N> {
    type Item = &'l T;
    type IntoIter = core::slice::Iter<'l, T>;
    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holds_up_to_its_capacity() {
        let mut l: List<usize, 3> = List::new();
        assert!(l.is_empty());
        assert!(l.push(1) && l.push(2) && l.push(3));
        assert!(!l.push(4), "full");
        assert_eq!(&*l, &[1, 2, 3]);
        assert_eq!(List::<usize, 3>::from_slice(&[1, 2, 3]), Some(l));
        assert_eq!(List::<usize, 3>::from_slice(&[1, 2, 3, 4]), None);
        assert_eq!(alloc::format!("{:?}", List::<usize, 4>::of(&[7, 8])), "[7, 8]");
        // Equality looks at the values held, not at the unused slots.
        let mut a = List::<usize, 4>::of(&[1, 9]);
        let b = List::<usize, 4>::of(&[1]);
        assert_ne!(a, b);
        a.len = 1;
        assert_eq!(a, b);
    }
}
