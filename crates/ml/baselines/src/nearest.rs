//! An exact nearest-neighbour index: brute force over every stored point, which is exact by
//! construction (no recall to measure) and, for the few thousand embeddings of a nominal safe
//! set, fast enough to score one step well within a control period. For the AE z-sim baseline
//! (the paper scores it as the mean squared error to the nearest safe embedding,
//! [`NearestIndex::nearest_mse`]) and PCA K-means' centroids.

/// Points of one dimension, stored row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct NearestIndex {
    dim: usize,
    points: Vec<f64>,
}

/// The nearest stored point to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Its position in the index (the first of equally near points).
    pub index: usize,
    /// Squared Euclidean distance to it.
    pub squared_distance: f64,
}

impl NearestIndex {
    /// An index of `points` (row-major, `dim` values each); `None` if `dim` is 0 or does not
    /// divide the values.
    pub fn new(dim: usize, points: Vec<f64>) -> Option<Self> {
        (dim > 0 && points.len().is_multiple_of(dim)).then_some(Self { dim, points })
    }

    /// Dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Points stored.
    pub fn len(&self) -> usize {
        self.points.len() / self.dim
    }

    /// Whether no point is stored.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Point `i`.
    pub fn point(&self, i: usize) -> &[f64] {
        &self.points[i * self.dim..(i + 1) * self.dim]
    }

    /// The nearest point to `query` (of length [`dim`](Self::dim)); `None` for an empty index.
    pub fn nearest(&self, query: &[f64]) -> Option<Nearest> {
        assert_eq!(query.len(), self.dim, "query of another dimension than the index");
        let mut best: Option<Nearest> = None;
        for (index, p) in self.points.chunks_exact(self.dim).enumerate() {
            let squared_distance = p.iter().zip(query).map(|(a, b)| (a - b) * (a - b)).sum::<f64>();
            if best.is_none_or(|b| squared_distance < b.squared_distance) {
                best = Some(Nearest { index, squared_distance });
            }
        }
        best
    }

    /// The mean squared error to the nearest point: its squared distance over the dimension.
    pub fn nearest_mse(&self, query: &[f64]) -> Option<f64> {
        self.nearest(query).map(|n| n.squared_distance / self.dim as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_placed_by_hand() {
        // A unit square's corners and a far point.
        let idx = NearestIndex::new(2, vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 1.0, 10.0, 10.0]).unwrap();
        assert_eq!(idx.len(), 5);
        let n = idx.nearest(&[0.9, 0.2]).unwrap();
        assert_eq!(n.index, 1);
        assert!((n.squared_distance - 0.05).abs() < 1e-12, "{n:?}");
        assert_eq!(idx.nearest(&[7.0, 6.0]).unwrap(), Nearest { index: 4, squared_distance: 9.0 + 16.0 });
        // On a point: distance 0; halfway between two: the first.
        assert_eq!(idx.nearest(&[0.0, 1.0]).unwrap().squared_distance, 0.0);
        assert_eq!(idx.nearest(&[0.5, 0.0]).unwrap().index, 0);
        assert_eq!(idx.nearest_mse(&[-3.0, -4.0]), Some(25.0 / 2.0));
        assert_eq!(NearestIndex::new(2, Vec::new()).unwrap().nearest(&[0.0, 0.0]), None);
        assert!(NearestIndex::new(2, vec![1.0]).is_none());
        assert!(NearestIndex::new(0, Vec::new()).is_none());
    }
}
