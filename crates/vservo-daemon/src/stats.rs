//! A fixed-size latency histogram (1 µs bins), allocated once, recorded without allocating.

/// Latencies in µs: 1 µs bins up to [`Histogram::SPAN_US`], then one overflow bin.
#[derive(Debug, Clone)]
pub struct Histogram {
    bins: Vec<u32>,
    count: u64,
    max_us: u64,
    sum_us: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// Percentiles of a [`Histogram`], µs.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Percentiles {
    /// Samples recorded.
    pub count: u64,
    /// Median.
    pub p50_us: u64,
    /// 99th percentile.
    pub p99_us: u64,
    /// Largest.
    pub max_us: u64,
    /// Mean.
    pub mean_us: f64,
}

impl Histogram {
    /// Span of the 1 µs bins.
    pub const SPAN_US: usize = 50_000;

    /// An empty histogram (allocates its bins now).
    #[must_use]
    pub fn new() -> Self {
        Self {
            bins: vec![0; Self::SPAN_US + 1],
            count: 0,
            max_us: 0,
            sum_us: 0,
        }
    }

    /// Records one latency. Allocation-free.
    pub fn record(&mut self, us: u64) {
        let i = usize::try_from(us).unwrap_or(usize::MAX).min(Self::SPAN_US);
        self.bins[i] = self.bins[i].saturating_add(1);
        self.count += 1;
        self.max_us = self.max_us.max(us);
        self.sum_us = self.sum_us.saturating_add(us);
    }

    /// The `q`-quantile (0..1), µs; the overflow bin reads as the maximum.
    #[must_use]
    pub fn quantile(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let target = ((q.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += u64::from(n);
            if seen >= target {
                return if i == Self::SPAN_US {
                    self.max_us
                } else {
                    i as u64
                };
            }
        }
        self.max_us
    }

    /// Median, p99, max and mean.
    #[must_use]
    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            count: self.count,
            p50_us: self.quantile(0.5),
            p99_us: self.quantile(0.99),
            max_us: self.max_us,
            mean_us: if self.count == 0 {
                0.0
            } else {
                self.sum_us as f64 / self.count as f64
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_of_a_known_sample() {
        let mut h = Histogram::new();
        for us in 1..=100 {
            h.record(us);
        }
        h.record(1_000_000);
        let p = h.percentiles();
        assert_eq!((p.count, p.p50_us, p.max_us), (101, 51, 1_000_000));
        assert_eq!(h.quantile(0.99), 100);
        assert_eq!(h.quantile(1.0), 1_000_000);
    }
}
