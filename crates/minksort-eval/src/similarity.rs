//! Similarity between a ground-truth row and a tracker row, computed exactly as TrackEval does.

/// `np.finfo('float').eps`, the tolerance TrackEval puts on every comparison.
pub const EPS: f64 = f64::EPSILON;

/// How a ground-truth object and a tracker output are compared.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Similarity {
    /// 2D box intersection over union (TrackEval's `_calculate_box_ious`, `xywh` format).
    BoxIou,
    /// 3D world-centre distance `d`: `max(0, 1 - d / d0)` (TrackEval's
    /// `_calculate_euclidean_similarity` with `zero_distance = d0`), `d0` in metres.
    Centre { d0: f64 },
}

impl Similarity {
    /// The default centre distance at which the similarity reaches 0 (5 cm).
    pub const DEFAULT_CENTRE_D0: f64 = 0.05;
}

/// Box IoU of two `left, top, width, height` boxes, with TrackEval's operation order: corners
/// are formed first (`x1 = x0 + w`) and areas are computed from the corners, degenerate boxes
/// (area <= eps) and unions <= eps give 0.
#[inline]
pub fn box_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let (ax0, ay0, ax1, ay1) = (a[0], a[1], a[0] + a[2], a[1] + a[3]);
    let (bx0, by0, bx1, by1) = (b[0], b[1], b[0] + b[2], b[1] + b[3]);
    let iw = (ax1.min(bx1) - ax0.max(bx0)).max(0.0);
    let ih = (ay1.min(by1) - ay0.max(by0)).max(0.0);
    let mut intersection = iw * ih;
    if intersection == 0.0 {
        return 0.0;
    }
    let area_a = (ax1 - ax0) * (ay1 - ay0);
    let area_b = (bx1 - bx0) * (by1 - by0);
    let mut union = area_a + area_b - intersection;
    if area_a <= EPS || area_b <= EPS || union <= EPS {
        intersection = 0.0;
    }
    if union <= EPS {
        union = 1.0;
    }
    intersection / union
}

/// Centre similarity `max(0, 1 - |a - b| / d0)` with numpy's summation order for the norm.
#[inline]
pub fn centre_similarity(a: &[f64; 3], b: &[f64; 3], d0: f64) -> f64 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    let d = (dx * dx + dy * dy + dz * dz).sqrt();
    (1.0 - d / d0).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_of_known_boxes() {
        let a = [0.0, 0.0, 10.0, 10.0];
        assert_eq!(box_iou(&a, &a), 1.0);
        // half overlap: 50 / 150
        assert!((box_iou(&a, &[5.0, 0.0, 10.0, 10.0]) - 1.0 / 3.0).abs() < 1e-15);
        // exactly one half
        assert_eq!(box_iou(&a, &[0.0, 0.0, 10.0, 20.0]), 0.5);
        // touching edges do not overlap
        assert_eq!(box_iou(&a, &[10.0, 0.0, 10.0, 10.0]), 0.0);
        // a zero-area box never overlaps
        assert_eq!(box_iou(&[0.0, 0.0, 0.0, 10.0], &a), 0.0);
        // nor one of area at most eps (TrackEval zeroes the intersection of either side's
        // such boxes), although it lies inside the other one
        let tiny = [1.0, 1.0, 1e-9, 1e-9];
        assert_eq!((box_iou(&tiny, &a), box_iou(&a, &tiny)), (0.0, 0.0));
        assert!(
            box_iou(&[1.0, 1.0, 1e-7, 1e-7], &a) > 0.0,
            "area 1e-14 > eps counts"
        );
    }

    #[test]
    fn centre_similarity_is_linear_in_distance() {
        let a = [0.0, 0.0, 0.0];
        assert_eq!(centre_similarity(&a, &a, 0.05), 1.0);
        assert!((centre_similarity(&a, &[0.0, 0.03, 0.04], 0.1) - 0.5).abs() < 1e-15);
        assert_eq!(centre_similarity(&a, &[0.2, 0.0, 0.0], 0.1), 0.0);
    }
}
