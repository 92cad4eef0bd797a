//! The paper's published numbers (reference facts, section 6), for the columns next to ours.

use crate::model::ModelKind;

/// Two-wire 50 test set: (median, mean) relative error [%] without and with augmentation.
pub fn baseline(m: ModelKind) -> Option<((f64, f64), (f64, f64))> {
    Some(match m {
        ModelKind::Transformer => ((16.65, 21.53), (15.31, 19.69)),
        ModelKind::Inbilstm => ((17.11, 21.50), (15.56, 19.57)),
        ModelKind::Mlp => ((19.13, 25.00), (17.08, 20.63)),
        ModelKind::Jacmlp => ((20.46, 24.49), (20.33, 24.74)),
        // Models the paper does not have.
        _ => return None,
    })
}

/// Mean inference time [ms], TensorFlow on an i7-9750H, at batch 1, 16, 128, 512.
pub fn timing(m: ModelKind, batch: usize) -> Option<f64> {
    let row = match m {
        ModelKind::Mlp => [5.0, 5.4, 8.4, 10.0],
        ModelKind::Jacmlp => [6.6, 6.7, 9.1, 14.1],
        ModelKind::Transformer => [43.7, 70.7, 302.0, 1151.0],
        ModelKind::Inbilstm => [236.0, 285.0, 427.0, 717.0],
        // Models the paper does not have.
        _ => return None,
    };
    [1, 16, 128, 512]
        .iter()
        .position(|b| *b == batch)
        .map(|i| row[i])
}

fn model_col(m: ModelKind) -> Option<usize> {
    match m {
        ModelKind::Mlp => Some(0),
        ModelKind::Transformer => Some(1),
        ModelKind::Inbilstm => Some(2),
        ModelKind::Jacmlp => Some(3),
        _ => None,
    }
}

/// Length generalisation, median relative error [%]: test length [cm], training length
/// [cm], scaled.
pub fn length(m: ModelKind, test_cm: u32, train_cm: u32, scaled: bool) -> Option<f64> {
    const ROWS: [(u32, u32, bool, [f64; 4]); 8] = [
        (45, 45, false, [22.2, 18.3, 19.1, 22.4]),
        (45, 50, false, [20.3, 22.9, 18.8, 21.4]),
        (45, 50, true, [20.1, 18.6, 19.5, 22.2]),
        (40, 40, false, [23.8, 19.6, 19.1, 26.0]),
        (40, 50, false, [27.7, 29.0, 24.2, 24.4]),
        (40, 50, true, [26.8, 20.0, 25.1, 24.7]),
        (55, 50, false, [41.5, 41.4, 36.6, 47.2]),
        (55, 50, true, [42.7, 43.3, 37.1, 49.2]),
    ];
    let c = model_col(m)?;
    ROWS.iter()
        .find(|r| r.0 == test_cm && r.1 == train_cm && r.2 == scaled)
        .map(|r| r.3[c])
}

/// Transfer, median relative error [%] on a target ("solar" or "braided"): fraction of the
/// target's training data, pretrained or not; `None` fraction = two-wire only.
pub fn transfer(
    m: ModelKind,
    target: &str,
    fraction: Option<f64>,
    pretrained: bool,
) -> Option<f64> {
    // Columns: 0.1 %, 0.1 % pre, 1 %, 1 % pre, 10 %, 10 % pre, 100 %, 100 % pre, only 2w.
    let table: [[f64; 9]; 4] = if target.starts_with("braided") {
        [
            [114.2, 154.2, 63.8, 39.9, 40.7, 28.3, 18.9, 24.9, 27.4],
            [111.6, 82.0, 62.2, 32.5, 38.0, 28.1, 29.1, 25.9, 30.5],
            [112.1, 73.8, 63.2, 29.2, 43.1, 25.6, 31.5, 24.2, 27.6],
            [158.2, 49.8, 47.6, 35.8, 34.2, 31.7, 31.4, 31.3, 31.0],
        ]
    } else if target.starts_with("solar") {
        [
            [116.0, 73.9, 70.1, 36.5, 44.2, 24.8, 42.7, 24.1, 25.5],
            [106.2, 96.7, 59.5, 35.1, 34.8, 27.5, 26.6, 20.9, 26.6],
            [104.6, 83.9, 80.5, 41.3, 37.6, 23.6, 30.9, 22.7, 26.0],
            [107.5, 42.0, 44.8, 40.3, 38.4, 30.5, 31.6, 26.5, 30.1],
        ]
    } else {
        return None;
    };
    let c = model_col(m)?;
    let col = match fraction {
        None => 8,
        Some(f) => {
            let base = [0.001, 0.01, 0.1, 1.0]
                .iter()
                .position(|x| (x - f).abs() < 1e-9)?;
            2 * base + usize::from(pretrained)
        }
    };
    Some(table[c][col])
}
