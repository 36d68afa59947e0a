//! Reading a service's Prometheus text exposition, as `wmwatch run` and `wmwatch load` do for
//! their summaries: a histogram's quantiles and the drop counters. (One sample:
//! [`crate::metrics::sample`].)

/// Estimates quantile `q` of a histogram in a text exposition, as Prometheus'
/// `histogram_quantile` does (linear within the bucket). `series` is the metric name without
/// `_bucket`, `labels` the other labels in exposition order (e.g. `stage="encode"`), or "".
/// Returns None if the histogram is absent or empty.
pub fn histogram_quantile(text: &str, series: &str, labels: &str, q: f64) -> Option<f64> {
    let prefix = format!("{series}_bucket{{");
    let mut wanted: Vec<&str> = labels.split(',').filter(|l| !l.is_empty()).collect();
    wanted.sort_unstable();
    let mut buckets: Vec<(f64, f64)> = text
        .lines()
        .filter_map(|l| l.strip_prefix(&prefix))
        .filter_map(|rest| {
            let (labels_part, value) = rest.split_once("} ")?;
            // Labels in any order (the encoder puts `le` first): compare the others as sets.
            let mut le = None;
            let mut others: Vec<&str> = vec![];
            for l in labels_part.split(',') {
                match l.strip_prefix("le=") {
                    Some(v) => le = Some(v.trim_matches('"')),
                    None => others.push(l),
                }
            }
            others.sort_unstable();
            if others != wanted {
                return None;
            }
            let le = le?;
            let le = if le == "+Inf" { f64::INFINITY } else { le.parse().ok()? };
            Some((le, value.split_whitespace().next()?.parse().ok()?))
        })
        .collect();
    buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total = buckets.last()?.1;
    if total <= 0.0 {
        return None;
    }
    let rank = q * total;
    let (mut lo, mut below) = (0.0, 0.0);
    for (le, count) in buckets {
        if count >= rank {
            if le.is_infinite() {
                return Some(lo);
            }
            let inside = (count - below).max(1e-12);
            return Some(lo + (le - lo) * ((rank - below) / inside).clamp(0.0, 1.0));
        }
        (lo, below) = (le, count);
    }
    None
}

/// Sums every sample of the counters (`*_total`) whose name has `dropped` or `lost` in it:
/// what a service has dropped of its input, by any reason, as one number.
pub fn dropped_total(text: &str) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter(|l| {
            let name = l.split(['{', ' ']).next().unwrap_or("");
            name.ends_with("_total") && (name.contains("dropped") || name.contains("lost"))
        })
        .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::sample;

    #[test]
    fn dropped_total_sums_the_drop_and_loss_counters_only() {
        let text = "# HELP a_dropped_total A\n# TYPE a_dropped_total counter\na_dropped_total{reason=\"full\"} 2\n\
                    a_dropped_total{reason=\"stale\"} 3\nb_frames_lost_total 4.5\nc_dropped_bytes 100\n\
                    d_sent_total 7\n";
        // 2 + 3 + 4.5; a gauge with `dropped` in its name and other counters do not count.
        assert_eq!(dropped_total(text), 9.5);
        assert_eq!(dropped_total(""), 0.0);
    }

    #[test]
    fn histogram_quantile_by_hand() {
        let text = "x_bucket{le=\"1.0\",stage=\"a\"} 2\nx_bucket{stage=\"a\",le=\"2.0\"} 6\nx_bucket{le=\"+Inf\",stage=\"a\"} 8\nx_bucket{le=\"1.0\",stage=\"b\"} 5\n";
        // 8 observations; the median (rank 4) lies in (1, 2], 2 below and 4 inside: 1 + 0.5.
        assert_eq!(histogram_quantile(text, "x", "stage=\"a\"", 0.5), Some(1.5));
        // Rank 1 of 8 is inside the first bucket (0, 1], 2 in it: 0.5.
        assert_eq!(histogram_quantile(text, "x", "stage=\"a\"", 0.125), Some(0.5));
        assert_eq!(histogram_quantile(text, "x", "stage=\"c\"", 0.5), None);
    }

    #[test]
    fn sample_reads_one_series() {
        let text = "# HELP x_total X\nx_total{robot=\"a\"} 3\nx_total{robot=\"ab\"} 5\n";
        assert_eq!(sample(text, "x_total{robot=\"a\"}"), Some(3.0));
        assert_eq!(sample(text, "x_total{robot=\"b\"}"), None);
    }
}
