//! A confusion matrix as a picture: counts in a 2×2 grid, shaded by the
//! share of their true class, with the chunk-level figures under it.

use crate::canvas::Canvas;
use sidefx_core::metrics::ConfusionMatrix;

/// A confusion matrix as a picture: counts in a 2×2 grid, shaded by the
/// share of their true class.
pub fn confusion_png(title: &str, c: &ConfusionMatrix) -> Vec<u8> {
    let (cell, left, top) = (110u32, 90u32, 44u32);
    let mut canvas = Canvas::new(left + 2 * cell + 20, top + 2 * cell + 40, [24, 26, 32]);
    let fg = [230, 230, 230];
    canvas.text(8, 8, title, fg);
    canvas.text(left, top - 14, "predicted +", fg);
    canvas.text(left + cell, top - 14, "predicted -", fg);
    canvas.text(8, top + cell / 2, "labeled +", fg);
    canvas.text(8, top + cell + cell / 2, "labeled -", fg);
    let cells = [[c.tp, c.fn_], [c.fp, c.tn]];
    for (r, counts) in cells.iter().enumerate() {
        let total = (counts[0] + counts[1]).max(1) as f64;
        for (col, &n) in counts.iter().enumerate() {
            let share = n as f64 / total;
            let good = r == col;
            let base = if good { [60, 170, 110] } else { [200, 80, 80] };
            let rgb = base.map(|v| (24.0 + (v as f64 - 24.0) * share) as u8);
            let (x, y) = (left + col as u32 * cell, top + r as u32 * cell);
            canvas.rect(x + 2, y + 2, cell - 4, cell - 4, rgb);
            canvas.text(x + 10, y + cell / 2 - 8, &n.to_string(), fg);
            canvas.text(
                x + 10,
                y + cell / 2 + 4,
                &format!("{:.0}%", share * 100.0),
                fg,
            );
        }
    }
    canvas.text(
        8,
        top + 2 * cell + 14,
        &format!(
            "recall {:.3}  bal.acc {:.3}  MCC {:.3}",
            c.recall(),
            c.balanced_accuracy(),
            c.mcc()
        ),
        fg,
    );
    canvas.img.encode_png()
}
