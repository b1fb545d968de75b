//! Proportional prioritised replay (Schaul et al. 2016, as Ape-X distributes it): a [`SumTree`]
//! over the ring's slots holding `(|td| + epsilon)^alpha`, stratified proportional sampling, and
//! importance weights `(N P(i))^-beta` normalised by the batch's largest (as Acme does).

/// A complete binary tree of sums over a fixed number of leaves: set a leaf and find the leaf a
/// prefix sum falls in, both O(log n). Allocated once (`2 * leaves.next_power_of_two()` f64).
#[derive(Debug, Clone)]
pub struct SumTree {
    /// `nodes[1]` is the root; the leaves are `nodes[width..width + leaves]`.
    nodes: Vec<f64>,
    width: usize,
    leaves: usize,
}

impl SumTree {
    /// A tree of `leaves` zero priorities.
    pub fn new(leaves: usize) -> Self {
        assert!(leaves > 0, "a sum tree needs a leaf");
        let width = leaves.next_power_of_two();
        Self { nodes: vec![0.0; 2 * width], width, leaves }
    }

    /// Leaves.
    pub fn len(&self) -> usize {
        self.leaves
    }

    /// Whether the tree has no leaves (never: see [`SumTree::new`]).
    pub fn is_empty(&self) -> bool {
        self.leaves == 0
    }

    /// Sum of every leaf.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// Leaf `index`'s value.
    pub fn get(&self, index: usize) -> f64 {
        assert!(index < self.leaves, "leaf {index} of {}", self.leaves);
        self.nodes[self.width + index]
    }

    /// Sets leaf `index` to `value` (finite, >= 0) and the sums above it.
    pub fn set(&mut self, index: usize, value: f64) {
        assert!(index < self.leaves, "leaf {index} of {}", self.leaves);
        assert!(value.is_finite() && value >= 0.0, "priority must be finite and >= 0, got {value}");
        let mut node = self.width + index;
        self.nodes[node] = value;
        // Recomputed from the children (not a running delta), so rounding never accumulates.
        while node > 1 {
            node /= 2;
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// Sets leaves `0..values.len()` (at most [`len`](Self::len); each finite and >= 0) and every
    /// sum above them, in O(n): the rest of the leaves are 0.
    pub fn fill(&mut self, values: &[f64]) {
        assert!(values.len() <= self.leaves, "{} values for {} leaves", values.len(), self.leaves);
        assert!(values.iter().all(|v| v.is_finite() && *v >= 0.0), "priorities must be finite and >= 0");
        self.nodes.iter_mut().for_each(|n| *n = 0.0);
        self.nodes[self.width..self.width + values.len()].copy_from_slice(values);
        for node in (1..self.width).rev() {
            self.nodes[node] = self.nodes[2 * node] + self.nodes[2 * node + 1];
        }
    }

    /// The leaf whose prefix-sum interval holds `mass` (clamped into `[0, total)`): leaf `i` is
    /// found for `mass` in `[sum of leaves < i, sum of leaves <= i)`. Zero leaves are never found
    /// while the total is positive.
    pub fn find(&self, mass: f64) -> usize {
        let mut mass = mass.max(0.0);
        let mut node = 1;
        while node < self.width {
            let left = self.nodes[2 * node];
            // Descend left when the mass is inside it, or when the right side is empty
            // (rounding can leave `mass` just past `left` with nothing to the right).
            if mass < left || self.nodes[2 * node + 1] <= 0.0 {
                node *= 2;
            } else {
                mass -= left;
                node = 2 * node + 1;
            }
        }
        let leaf = (node - self.width).min(self.leaves - 1);
        debug_assert!(self.total() <= 0.0 || self.get(leaf) > 0.0 || self.leaves == 1);
        leaf
    }
}

/// The `[replay]` prioritisation settings in force (alpha > 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prioritization {
    /// alpha: priorities are `(|td| + epsilon)^alpha` (0 would be uniform).
    pub alpha: f64,
    /// beta: the importance weight is `(N P(i))^-beta`, normalised by the batch's largest.
    pub beta: f64,
    /// epsilon: keeps every transition's probability above 0.
    pub epsilon: f64,
}

impl Prioritization {
    /// The stored leaf value for a TD error's magnitude (non-finite or negative counts as 0).
    pub fn leaf_value(&self, td_abs: f64) -> f64 {
        let td = if td_abs.is_finite() { td_abs.max(0.0) } else { 0.0 };
        (td + self.epsilon).powf(self.alpha)
    }

    /// Importance weights for leaf values `values` drawn from a tree of `total` over `held`
    /// transitions: `(held * value / total)^-beta`, each over the batch's largest (so in (0, 1]).
    pub fn weights(&self, values: &[f64], total: f64, held: usize, out: &mut Vec<f32>) {
        out.clear();
        out.extend(values.iter().map(|&v| (held as f64 * v / total).powf(-self.beta) as f32));
        let max = out.iter().copied().fold(0.0f32, f32::max);
        if max > 0.0 && max.is_finite() {
            out.iter_mut().for_each(|w| *w /= max);
        } else {
            out.iter_mut().for_each(|w| *w = 1.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn sums_and_finds_leaves_by_prefix_mass() {
        let mut tree = SumTree::new(5); // width 8: three unused leaves
        for (i, v) in [1.0, 0.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            tree.set(i, v);
        }
        assert_eq!(tree.total(), 10.0);
        assert_eq!(tree.find(0.0), 0);
        assert_eq!(tree.find(0.999), 0);
        assert_eq!(tree.find(1.0), 2, "the zero leaf 1 is skipped");
        assert_eq!(tree.find(2.999), 2);
        assert_eq!(tree.find(3.0), 3);
        assert_eq!(tree.find(6.0), 4);
        assert_eq!(tree.find(9.999), 4);
        assert_eq!(tree.find(10.0), 4, "mass at the total stays on the last non-zero leaf");
        assert_eq!(tree.find(1e9), 4);
        assert_eq!(tree.find(-1.0), 0);
        tree.set(4, 0.0);
        assert_eq!(tree.total(), 6.0);
        assert_eq!(tree.find(5.9999), 3);
        assert_eq!(tree.find(7.0), 3, "past the total with the tail empty");
        assert_eq!(tree.get(2), 2.0);
    }

    #[test]
    fn sampling_frequencies_follow_the_priorities() {
        let mut tree = SumTree::new(4);
        let values = [1.0, 2.0, 3.0, 4.0];
        for (i, &v) in values.iter().enumerate() {
            tree.set(i, v);
        }
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut counts = [0u32; 4];
        let draws = 100_000;
        for _ in 0..draws {
            counts[tree.find(rng.random::<f64>() * tree.total())] += 1;
        }
        for (count, v) in counts.iter().zip(values) {
            let expected = draws as f64 * v / 10.0;
            // Binomial standard deviation is below 160 here: 4 sigma.
            assert!((*count as f64 - expected).abs() < 640.0, "counts {counts:?}");
        }
    }

    #[test]
    fn set_keeps_the_root_exact_after_many_updates() {
        let mut tree = SumTree::new(1000);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100_000 {
            tree.set(rng.random_range(0..1000), rng.random::<f64>());
        }
        let sum: f64 = (0..1000).map(|i| tree.get(i)).sum();
        assert!((tree.total() - sum).abs() < 1e-9 * sum, "{} vs {sum}", tree.total());
    }

    #[test]
    fn fill_equals_setting_every_leaf() {
        let values: Vec<f64> = (0..37).map(|i| (i as f64 * 0.7).sin().abs()).collect();
        let mut set = SumTree::new(50);
        for (i, &v) in values.iter().enumerate() {
            set.set(i, v);
        }
        let mut filled = SumTree::new(50);
        filled.set(45, 9.0);
        filled.fill(&values);
        assert_eq!(filled.nodes, set.nodes);
    }

    #[test]
    fn importance_weights_are_normalised_by_the_batch_largest() {
        let p = Prioritization { alpha: 0.6, beta: 0.5, epsilon: 1e-3 };
        let mut out = Vec::new();
        // Leaf values 1 and 4 of a total 10 over 10 transitions: N P = 1 and 4.
        p.weights(&[1.0, 4.0, 1.0], 10.0, 10, &mut out);
        assert_eq!(out[0], 1.0);
        assert!((out[1] - 0.5).abs() < 1e-6, "4^-0.5 = 0.5, got {}", out[1]);
        assert_eq!(out[2], 1.0);
        assert!((p.leaf_value(0.999) - 1.0f64.powf(0.6)).abs() < 1e-12);
        assert_eq!(p.leaf_value(f64::NAN), 1e-3f64.powf(0.6));
        let uniform = Prioritization { beta: 0.0, ..p };
        uniform.weights(&[1.0, 4.0], 10.0, 10, &mut out);
        assert_eq!(out, [1.0, 1.0]);
    }
}
