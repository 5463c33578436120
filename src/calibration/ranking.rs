//! Ranking metrics of an uncertainty score (higher = less certain) against a per-detection outcome: the AUROC of
//! a binary event (the estimate is wrong; the detection is out of domain), its ROC curve, the risk–coverage curve
//! of selective prediction and its area (AURC, Geifman et al. 2019), and selective means of any per-detection
//! value (e.g. the average recall of the retained detections).
//!
//! Ties are averaged, never broken by input order:
//! - AUROC is the Mann–Whitney statistic with ½ per tied (positive, negative) pair, computed from mid-ranks; this
//!   is exactly scikit-learn's `roc_auc_score` (the trapezoid under the ROC curve with one point per distinct
//!   score).
//! - Selective means at coverage k/n are the expectation over random orders of tied scores: when the k-th most
//!   certain detection falls inside a tie group of g detections whose values sum to G, with a detections (sum S)
//!   before the group, the mean is (S + (k − a)·G/g)/k.
//! - AURC = (1/n)·Σ_{k=1..n} risk(k), with risk = the selective mean of a 0/1 loss.
//!
//! Errors: empty or mismatched inputs and non-finite scores or values, naming the array and the index. An AUROC
//! with one class absent is `None` (there is no ranking to score), never NaN.

use crate::{Error, Result};

fn validate(what: &str, scores: &[f64], n: usize) -> Result<()> {
    if scores.is_empty() {
        return Err(Error::invalid(what, "empty set: at least one detection is needed"));
    }
    if scores.len() != n {
        return Err(Error::shape(format!("{what}.outcome"), &[scores.len()], &[n]));
    }
    if let Some(i) = scores.iter().position(|s| !s.is_finite()) {
        return Err(Error::invalid(format!("{what}.score[{i}]"), format!("not finite: {}", scores[i])));
    }
    Ok(())
}

/// Indices sorted by increasing score (stable), and the tie groups as `[start, end)` ranges of that order.
fn tie_groups(scores: &[f64]) -> (Vec<usize>, Vec<(usize, usize)>) {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]).then(a.cmp(&b)));
    let mut groups = Vec::new();
    let mut a = 0;
    while a < order.len() {
        let mut b = a + 1;
        while b < order.len() && scores[order[b]] == scores[order[a]] {
            b += 1;
        }
        groups.push((a, b));
        a = b;
    }
    (order, groups)
}

/// AUROC of `scores` for the event `positive` (higher score = more likely positive): the Mann–Whitney U over
/// P·N with mid-ranks for ties (= scikit-learn's `roc_auc_score`). `None` when every item is of one class.
pub fn auroc(scores: &[f64], positive: &[bool]) -> Result<Option<f64>> {
    validate("auroc", scores, positive.len())?;
    let p = positive.iter().filter(|&&x| x).count();
    let n = positive.len() - p;
    if p == 0 || n == 0 {
        return Ok(None);
    }
    let (order, groups) = tie_groups(scores);
    let mut rank_sum_pos = 0.0;
    for (a, b) in groups {
        // 1-based ranks a+1 ..= b, mean (a + 1 + b)/2.
        let mid = (a + 1 + b) as f64 / 2.0;
        rank_sum_pos += mid * order[a..b].iter().filter(|&&i| positive[i]).count() as f64;
    }
    let (pf, nf) = (p as f64, n as f64);
    Ok(Some((rank_sum_pos - pf * (pf + 1.0) / 2.0) / (pf * nf)))
}

/// The ROC curve as (false-positive rate, true-positive rate) points from (0, 0) to (1, 1), one per distinct
/// score from the highest down (scikit-learn's `roc_curve` with `drop_intermediate=False`). `None` when one class
/// is absent.
pub fn roc_curve(scores: &[f64], positive: &[bool]) -> Result<Option<Vec<[f64; 2]>>> {
    validate("roc_curve", scores, positive.len())?;
    let p = positive.iter().filter(|&&x| x).count();
    let n = positive.len() - p;
    if p == 0 || n == 0 {
        return Ok(None);
    }
    let (order, groups) = tie_groups(scores);
    let mut pts = vec![[0.0, 0.0]];
    let (mut tp, mut fp) = (0usize, 0usize);
    for &(a, b) in groups.iter().rev() {
        for &i in &order[a..b] {
            if positive[i] {
                tp += 1;
            } else {
                fp += 1;
            }
        }
        pts.push([fp as f64 / n as f64, tp as f64 / p as f64]);
    }
    Ok(Some(pts))
}

/// Per k = 1..=n, the mean of `values` over the k detections with the lowest `uncertainty`, ties averaged (see
/// the module docs). `values[i]` belongs to detection i.
pub fn selective_means(uncertainty: &[f64], values: &[f64]) -> Result<Vec<f64>> {
    validate("selective_means", uncertainty, values.len())?;
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(format!("selective_means.value[{i}]"), format!("not finite: {}", values[i])));
    }
    let (order, groups) = tie_groups(uncertainty);
    let mut out = Vec::with_capacity(values.len());
    let mut before = 0.0;
    for (a, b) in groups {
        let g = (b - a) as f64;
        let group_sum: f64 = order[a..b].iter().map(|&i| values[i]).sum();
        for k in a + 1..=b {
            out.push((before + (k - a) as f64 * group_sum / g) / k as f64);
        }
        before += group_sum;
    }
    Ok(out)
}

/// Area under the risk–coverage curve: the mean over k = 1..=n of the selective mean of the 0/1 loss `wrong`.
pub fn aurc(uncertainty: &[f64], wrong: &[bool]) -> Result<f64> {
    let loss: Vec<f64> = wrong.iter().map(|&w| if w { 1.0 } else { 0.0 }).collect();
    let risks = selective_means(uncertainty, &loss)?;
    Ok(risks.iter().sum::<f64>() / risks.len() as f64)
}

/// The AURC of a perfect ranking (every correct detection before every wrong one): the floor any score can reach.
pub fn oracle_aurc(wrong: &[bool]) -> f64 {
    let n = wrong.len();
    let w = wrong.iter().filter(|&&x| x).count();
    if n == 0 {
        return 0.0;
    }
    (1..=n).map(|k| k.saturating_sub(n - w) as f64 / k as f64).sum::<f64>() / n as f64
}

/// Detections kept at coverage c of n: ⌈c·n⌉, at least 1 (c ∈ (0, 1]).
pub fn kept_at_coverage(coverage: f64, n: usize) -> Result<usize> {
    if !(coverage > 0.0 && coverage <= 1.0) {
        return Err(Error::invalid("coverage", format!("must be in (0, 1], got {coverage}")));
    }
    // The 1e-9 keeps 0.8·10 = 8.000000000000002 from becoming 9.
    Ok((((coverage * n as f64) - 1e-9).ceil() as usize).clamp(1, n.max(1)))
}
