//! The world model's training figures (`wmwatch train`'s `loss-curve.png`): a model's train
//! and validation loss per epoch and term, and every ensemble member's validation loss. Each
//! figure's data is its own function, tested apart from the drawing.

use wmwatch_model::{EpochRecord, ModelCard};
use wmwatch_plot::{Axes, Marker, PALETTE, Series, line_chart};

/// A model's curves (train total, val total, val 2 l_z, val l_nll, the paper's weights) and a
/// mark at its best epoch.
pub fn loss_series(card: &ModelCard) -> (Vec<Series>, Vec<Marker>) {
    let pts = |f: &dyn Fn(&EpochRecord) -> f64| card.epochs.iter().map(|r| (f64::from(r.epoch), f(r))).collect();
    let series = vec![
        Series { name: "train total".into(), color: PALETTE[0], points: pts(&|r| r.train.total) },
        Series { name: "val total".into(), color: PALETTE[1], points: pts(&|r| r.val.total) },
        Series { name: "val 2 l_z".into(), color: PALETTE[2], points: pts(&|r| 2.0 * r.val.latent) },
        Series { name: "val l_nll".into(), color: PALETTE[3], points: pts(&|r| r.val.nll) },
    ];
    let marks =
        card.best_epoch.iter().map(|&e| Marker { at: f64::from(e), label: "best".into(), color: PALETTE[4] }).collect();
    (series, marks)
}

/// A model's loss curve, PNG.
pub fn loss_curve(card: &ModelCard) -> Vec<u8> {
    let (series, marks) = loss_series(card);
    // NLL goes negative as sigma shrinks: a linear axis.
    line_chart(&Axes::new("world model loss", "epoch", "loss (paper weights)"), &series, &marks, &[])
}

/// Every member's validation loss per epoch, one line each.
pub fn ensemble_series(cards: &[ModelCard]) -> Vec<Series> {
    cards
        .iter()
        .enumerate()
        .map(|(k, c)| Series {
            name: format!("member {k} val total"),
            color: PALETTE[k % PALETTE.len()],
            points: c.epochs.iter().map(|r| (f64::from(r.epoch), r.val.total)).collect(),
        })
        .collect()
}

/// An ensemble's loss curve (every member's validation loss), PNG.
pub fn ensemble_loss_curve(cards: &[ModelCard]) -> Vec<u8> {
    let axes = Axes::new("ensemble members' validation loss", "epoch", "loss (paper weights)");
    line_chart(&axes, &ensemble_series(cards), &[], &[])
}

#[cfg(test)]
mod tests {
    use wmwatch_model::{Ensemble, LossTerms};

    use super::*;
    use crate::fixture::Fixture;

    fn card() -> ModelCard {
        let f = Fixture::with_model();
        let (_, mut cards) = Ensemble::load(&f.model).unwrap();
        let mut card = cards.remove(0);
        let record = card.epochs[0].clone();
        let terms = |total, latent, nll| LossTerms { total, latent, nll, ..LossTerms::default() };
        card.epochs = vec![
            EpochRecord { epoch: 0, train: terms(3.0, 0.0, 0.0), val: terms(2.0, 0.25, -1.0), ..record.clone() },
            EpochRecord { epoch: 1, train: terms(1.5, 0.0, 0.0), val: terms(1.0, 0.125, -2.0), ..record },
        ];
        card.best_epoch = Some(1);
        card
    }

    #[test]
    fn a_models_curves_by_hand() {
        let card = card();
        let (series, marks) = loss_series(&card);
        let got: Vec<(&str, &[(f64, f64)])> = series.iter().map(|s| (s.name.as_str(), s.points.as_slice())).collect();
        assert_eq!(
            got,
            [
                ("train total", &[(0.0, 3.0), (1.0, 1.5)][..]),
                ("val total", &[(0.0, 2.0), (1.0, 1.0)][..]),
                ("val 2 l_z", &[(0.0, 0.5), (1.0, 0.25)][..]),
                ("val l_nll", &[(0.0, -1.0), (1.0, -2.0)][..]),
            ]
        );
        assert_eq!(marks.iter().map(|m| (m.at, m.label.as_str())).collect::<Vec<_>>(), [(1.0, "best")]);
        assert!(loss_curve(&card).starts_with(b"\x89PNG"));

        let cards = [card.clone(), card];
        let members = ensemble_series(&cards);
        assert_eq!(
            members.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(),
            ["member 0 val total", "member 1 val total"]
        );
        assert_eq!(members[1].points, [(0.0, 2.0), (1.0, 1.0)]);
        assert!(ensemble_loss_curve(&cards).starts_with(b"\x89PNG"));
    }
}
