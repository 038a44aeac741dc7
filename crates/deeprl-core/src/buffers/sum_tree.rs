//! Segment trees over priorities: sums for proportional sampling, minima for the
//! largest importance weight. Both are complete binary trees in one array (root at 1,
//! leaves at `leaves..2 * leaves`), so updates and queries take `O(log n)`.

use crate::error::{CoreError, Result};

fn leaf_count(capacity: usize) -> Result<usize> {
    if capacity == 0 {
        return Err(CoreError::InvalidArgument("tree capacity must be at least 1".into()));
    }
    capacity
        .checked_next_power_of_two()
        .ok_or_else(|| CoreError::InvalidArgument(format!("tree capacity {capacity} is too big")))
}

fn check_value(index: usize, capacity: usize, value: f64) -> Result<()> {
    if index >= capacity {
        return Err(CoreError::Shape(format!("tree index {index} is out of range for capacity {capacity}")));
    }
    if !(value.is_finite() && value >= 0.0) {
        return Err(CoreError::InvalidArgument(format!(
            "tree value at index {index} must be finite and non-negative, got {value}"
        )));
    }
    Ok(())
}

/// A sum-tree: non-negative values with `O(log n)` update, prefix sum and inverse
/// prefix-sum search (sampling an index with probability proportional to its value).
#[derive(Clone, Debug)]
pub struct SumTree {
    capacity: usize,
    leaves: usize,
    nodes: Vec<f64>,
}

impl SumTree {
    /// A tree of `capacity` values, all 0.
    pub fn new(capacity: usize) -> Result<Self> {
        let leaves = leaf_count(capacity)?;
        Ok(Self { capacity, leaves, nodes: vec![0.0; 2 * leaves] })
    }

    /// Number of values.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets value `index` (finite, non-negative).
    pub fn set(&mut self, index: usize, value: f64) -> Result<()> {
        check_value(index, self.capacity, value)?;
        let mut node = self.leaves + index;
        self.nodes[node] = value;
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
        Ok(())
    }

    /// Value `index`, if in range.
    pub fn get(&self, index: usize) -> Option<f64> {
        (index < self.capacity).then(|| self.nodes[self.leaves + index])
    }

    /// Sum of all values.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Sum of values `0..end` (`end` is clamped to the capacity).
    pub fn prefix_sum(&self, end: usize) -> f64 {
        let (mut lo, mut hi) = (self.leaves, self.leaves + end.min(self.capacity));
        let mut sum = 0.0;
        while lo < hi {
            if lo % 2 == 1 {
                sum += self.nodes[lo];
                lo += 1;
            }
            if hi % 2 == 1 {
                hi -= 1;
                sum += self.nodes[hi];
            }
            lo /= 2;
            hi /= 2;
        }
        sum
    }

    /// The index `i` with `prefix_sum(i) <= mass < prefix_sum(i + 1)`, i.e. the value that
    /// mass `mass ∈ [0, total)` falls into. Rounding never leads to a zero-valued index
    /// while a positive one exists: a descent never enters an empty subtree.
    pub fn find_prefix(&self, mass: f64) -> usize {
        let mut node = 1;
        let mut mass = mass.max(0.0);
        while node < self.leaves {
            let left = 2 * node;
            let (left_sum, right_sum) = (self.nodes[left], self.nodes[left + 1]);
            // Into an empty subtree only when both are empty.
            let go_left = right_sum <= 0.0 || (left_sum > 0.0 && mass < left_sum);
            if go_left {
                node = left;
            } else {
                mass -= left_sum;
                node = left + 1;
            }
        }
        (node - self.leaves).min(self.capacity - 1)
    }
}

/// A min-tree: values with `O(log n)` update and minimum. Unset values are `+∞`.
#[derive(Clone, Debug)]
pub struct MinTree {
    capacity: usize,
    leaves: usize,
    nodes: Vec<f64>,
}

impl MinTree {
    /// A tree of `capacity` values, all `+∞`.
    pub fn new(capacity: usize) -> Result<Self> {
        let leaves = leaf_count(capacity)?;
        Ok(Self { capacity, leaves, nodes: vec![f64::INFINITY; 2 * leaves] })
    }

    /// Number of values.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Sets value `index` (finite, non-negative).
    pub fn set(&mut self, index: usize, value: f64) -> Result<()> {
        check_value(index, self.capacity, value)?;
        let mut node = self.leaves + index;
        self.nodes[node] = value;
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node].min(self.nodes[2 * node + 1]);
        }
        Ok(())
    }

    /// Value `index`, if in range (`+∞` if never set).
    pub fn get(&self, index: usize) -> Option<f64> {
        (index < self.capacity).then(|| self.nodes[self.leaves + index])
    }

    /// The smallest value (`+∞` if none was set).
    pub fn min(&self) -> f64 {
        self.nodes[1]
    }
}
