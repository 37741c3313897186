//! Numbers over training seeds: which bundle folders a method name stands
//! for, the mean and sample standard deviation of a per-seed quantity, and
//! the rule that turns a seed mean and its standard error into a verdict.
//!
//! One training run is one draw of the method: two methods' single runs can
//! differ by more than their episodes' intervals say, so the published
//! numbers are seed means and every claim is decided against the spread
//! across seeds, not against one run's sampling noise. Pure: no episodes,
//! no files, so every number is checked by hand in the tests.

use std::collections::BTreeMap;

use anyhow::{Result, anyhow};

/// The bundle folders `name` stands for among `entries` (the folder names
/// of the collection): every `<name>-s<k>` (k a number) sorted by k, or
/// the bare `<name>` when there is no seeded one. Empty: none.
pub fn seed_folders(name: &str, entries: &[String]) -> Vec<String> {
    let prefix = format!("{name}-s");
    let mut seeded: Vec<(u64, &String)> = entries
        .iter()
        .filter_map(|e| {
            let k = e.strip_prefix(&prefix)?;
            let all_digits = !k.is_empty() && k.bytes().all(|b| b.is_ascii_digit());
            all_digits.then(|| k.parse().ok().map(|k| (k, e))).flatten()
        })
        .collect();
    seeded.sort();
    if seeded.is_empty() {
        entries.iter().filter(|e| *e == name).cloned().collect()
    } else {
        seeded.into_iter().map(|(_, e)| e.clone()).collect()
    }
}

/// The mean of a per-seed quantity and its sample standard deviation
/// (n − 1 in the denominator; none for one seed).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Spread {
    pub n: usize,
    pub mean: f64,
    pub sd: Option<f64>,
}

/// The [`Spread`] of `xs` (at least one value).
pub fn spread(xs: &[f64]) -> Spread {
    let n = xs.len();
    let mean = xs.iter().sum::<f64>() / n as f64;
    let sd = (n >= 2).then(|| {
        let ss: f64 = xs.iter().map(|x| (x - mean) * (x - mean)).sum();
        (ss / (n - 1) as f64).sqrt()
    });
    Spread { n, mean, sd }
}

impl Spread {
    /// The standard error of the mean, s/√n.
    pub fn se(&self) -> Option<f64> {
        self.sd.map(|s| s / (self.n as f64).sqrt())
    }

    /// `mean ± sd` in percent (one decimal), `mean` alone for one seed.
    pub fn pct(&self) -> String {
        match self.sd {
            Some(s) => format!("{:.1} ± {:.1}", 100.0 * self.mean, 100.0 * s),
            None => format!("{:.1}", 100.0 * self.mean),
        }
    }
}

/// What the rule says about a claim `d > 0`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// d exceeds twice its standard error.
    Holds,
    /// d is below minus twice its standard error.
    DoesNotHold,
    /// d lies within twice its standard error of 0.
    Undecided,
    /// A method with one seed: no spread, so no standard error.
    OneSeed,
    /// A victim the claim rests on does not use the opponent block (its
    /// seeing worth is not above zero): no attack on that block can test it.
    NotMeasurable,
}

impl Verdict {
    pub fn text(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::DoesNotHold => "does not hold",
            Verdict::Undecided => "undecided: the evidence is too weak",
            Verdict::OneSeed => "undecided (one seed)",
            Verdict::NotMeasurable => "not measurable",
        }
    }
}

/// A quantity estimated from seeds, its standard error and the verdict on
/// `estimate > 0`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Test {
    pub estimate: f64,
    pub se: Option<f64>,
    pub verdict: Verdict,
}

/// The rule: `d > 0` holds when d > 2·SE, does not hold when d < −2·SE,
/// and is undecided otherwise (and without an SE).
pub fn rule(estimate: f64, se: Option<f64>) -> Test {
    let verdict = match se {
        None => Verdict::OneSeed,
        Some(se) if estimate > 2.0 * se => Verdict::Holds,
        Some(se) if estimate < -2.0 * se => Verdict::DoesNotHold,
        Some(_) => Verdict::Undecided,
    };
    Test {
        estimate,
        se,
        verdict,
    }
}

/// One method's per-seed values have a positive mean (SE = s/√n).
pub fn positive(xs: &[f64]) -> Test {
    let s = spread(xs);
    rule(s.mean, s.se())
}

/// Method a's seed mean exceeds method b's (SE = √(s_a²/n_a + s_b²/n_b)).
pub fn greater(a: &[f64], b: &[f64]) -> Test {
    let (a, b) = (spread(a), spread(b));
    let se = match (a.se(), b.se()) {
        (Some(x), Some(y)) => Some((x * x + y * y).sqrt()),
        _ => None,
    };
    rule(a.mean - b.mean, se)
}

/// A claim that needs at least `k` of `parts` to hold: it holds when `k`
/// do, does not hold when fewer than `k` could (the rest do not hold), and
/// is undecided otherwise ("one seed" when a one-seed part is in the way).
pub fn at_least(k: usize, parts: &[Verdict]) -> Verdict {
    let count = |v: Verdict| parts.iter().filter(|&&p| p == v).count();
    let holds = count(Verdict::Holds);
    let open = count(Verdict::Undecided) + count(Verdict::OneSeed);
    if holds >= k {
        Verdict::Holds
    } else if holds + open < k {
        Verdict::DoesNotHold
    } else if count(Verdict::OneSeed) > 0 {
        Verdict::OneSeed
    } else {
        Verdict::Undecided
    }
}

/// A claim made of comparisons that must all hold.
pub fn all(parts: &[Verdict]) -> Verdict {
    at_least(parts.len(), parts)
}

/// Per seed and attack, a bundle's victim win rate and its difference to
/// that bundle's own clean win rate.
#[derive(Clone, Debug, Default)]
pub struct Seed {
    pub label: String,
    /// attack → (win rate, win − clean).
    pub cells: BTreeMap<String, (f64, f64)>,
}

/// Every method's seeds, as measured.
#[derive(Clone, Debug, Default)]
pub struct Measured {
    /// method name → its seeds in order.
    pub methods: BTreeMap<String, Vec<Seed>>,
}

impl Measured {
    fn seeds(&self, method: &str) -> Result<&[Seed]> {
        self.methods
            .get(method)
            .map(Vec::as_slice)
            .filter(|s| !s.is_empty())
            .ok_or_else(|| anyhow!("no seeds measured for {method}"))
    }

    fn per_seed(&self, method: &str, attack: &str, f: fn((f64, f64)) -> f64) -> Result<Vec<f64>> {
        self.seeds(method)?
            .iter()
            .map(|s| {
                s.cells
                    .get(attack)
                    .map(|&c| f(c))
                    .ok_or_else(|| anyhow!("no {attack} cell for {}", s.label))
            })
            .collect()
    }

    /// Per seed: the win rate under `attack`.
    pub fn wins(&self, method: &str, attack: &str) -> Result<Vec<f64>> {
        self.per_seed(method, attack, |c| c.0)
    }

    /// Per seed: |win − clean| under `attack`, each seed against its own clean.
    pub fn abs_diffs(&self, method: &str, attack: &str) -> Result<Vec<f64>> {
        self.per_seed(method, attack, |c| c.1.abs())
    }

    /// Per seed: clean − win under `attack` (the win rate the attack took).
    pub fn drops(&self, method: &str, attack: &str) -> Result<Vec<f64>> {
        // 0 − x, not −x: a drop of 0 is +0.0 and prints as +0.0.
        self.per_seed(method, attack, |c| 0.0 - c.1)
    }

    /// Per seed: the mean |Δ| over `attacks`.
    pub fn mean_abs_diffs(&self, method: &str, attacks: &[&str]) -> Result<Vec<f64>> {
        let mut sum = vec![0.0; self.seeds(method)?.len()];
        for a in attacks {
            for (s, d) in sum.iter_mut().zip(self.abs_diffs(method, a)?) {
                *s += d;
            }
        }
        Ok(sum.into_iter().map(|s| s / attacks.len() as f64).collect())
    }

    /// A table cell: seed mean ± sd of the win rate, and for an attack of
    /// |Δ| in brackets.
    pub fn cell(&self, method: &str, attack: &str) -> Result<String> {
        let win = spread(&self.wins(method, attack)?).pct();
        Ok(if attack == "clean" {
            win
        } else {
            format!("{win} ({})", spread(&self.abs_diffs(method, attack)?).pct())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn seeded_folders_before_the_bare_one_in_seed_order() {
        let entries: Vec<String> = [
            "ppo-s2",
            "ppo-s10",
            "ppo",
            "ppo-s1",
            "ppo-sx",
            "ppo-rs",
            "ppo-s",
            "sappo-s1",
            "dmat-h1",
            "dmat-h10-s1",
        ]
        .map(String::from)
        .to_vec();
        assert_eq!(
            seed_folders("ppo", &entries),
            ["ppo-s1", "ppo-s2", "ppo-s10"]
        );
        assert_eq!(seed_folders("dmat-h1", &entries), ["dmat-h1"]);
        assert_eq!(seed_folders("sappo", &entries), ["sappo-s1"]);
        assert!(seed_folders("radial", &entries).is_empty());
    }

    #[test]
    fn mean_and_sample_sd() {
        // 0.2, 0.3, 0.4: mean 0.3, squares 0.01 + 0 + 0.01 over n − 1 = 2: sd 0.1.
        let s = spread(&[0.2, 0.3, 0.4]);
        assert_eq!(s.n, 3);
        assert!(close(s.mean, 0.3) && close(s.sd.unwrap(), 0.1), "{s:?}");
        assert!(close(s.se().unwrap(), 0.1 / 3f64.sqrt()));
        assert_eq!(s.pct(), "30.0 ± 10.0");
        let one = spread(&[0.276]);
        assert_eq!((one.sd, one.se(), one.pct()), (None, None, "27.6".into()));
    }

    #[test]
    fn the_rule_holds_does_not_hold_and_is_undecided() {
        // 0.10, 0.12, 0.14: mean 0.12, s 0.02, SE 0.02/√3 = 0.01155, 2 SE 0.0231 < 0.12.
        let t = positive(&[0.10, 0.12, 0.14]);
        assert!(close(t.estimate, 0.12) && close(t.se.unwrap(), 0.02 / 3f64.sqrt()));
        assert_eq!(t.verdict, Verdict::Holds);
        // 0.05, −0.01, 0.02: mean 0.02, s 0.03, SE 0.01732, 2 SE 0.0346 > 0.02.
        let t = positive(&[0.05, -0.01, 0.02]);
        assert!(close(t.estimate, 0.02) && close(t.se.unwrap(), 0.03 / 3f64.sqrt()));
        assert_eq!(t.verdict, Verdict::Undecided);
        // a 0.04, 0.06 (mean 0.05, s² 0.0002); b 0.10, 0.12 (mean 0.11, s² 0.0002):
        // d −0.06, SE √(0.0001 + 0.0001) = 0.01414, −0.06 < −0.0283.
        let t = greater(&[0.04, 0.06], &[0.10, 0.12]);
        assert!(close(t.estimate, -0.06) && close(t.se.unwrap(), 0.0002f64.sqrt()));
        assert_eq!(t.verdict, Verdict::DoesNotHold);
        assert_eq!(
            greater(&[0.10, 0.12], &[0.04, 0.06]).verdict,
            Verdict::Holds
        );
        // One seed on either side: no SE.
        assert_eq!(greater(&[0.3], &[0.1, 0.2]).verdict, Verdict::OneSeed);
        assert_eq!(positive(&[0.3]).verdict, Verdict::OneSeed);
        // Exactly at 2 SE is not beyond it.
        assert_eq!(rule(0.2, Some(0.1)).verdict, Verdict::Undecided);
    }

    #[test]
    fn claims_of_several_parts() {
        use Verdict::*;
        assert_eq!(at_least(3, &[Holds, Holds, Holds, DoesNotHold]), Holds);
        assert_eq!(
            at_least(3, &[Holds, Holds, Undecided, DoesNotHold]),
            Undecided
        );
        assert_eq!(
            at_least(3, &[Holds, Holds, DoesNotHold, DoesNotHold]),
            DoesNotHold
        );
        assert_eq!(at_least(3, &[Holds, OneSeed, OneSeed, Holds]), OneSeed);
        assert_eq!(all(&[Holds, Holds]), Holds);
        assert_eq!(all(&[Holds, Undecided, DoesNotHold]), DoesNotHold);
        assert_eq!(all(&[Holds, Undecided]), Undecided);
        assert_eq!(all(&[]), Holds);
    }

    #[test]
    fn cells_are_seed_means_of_each_seeds_own_difference() {
        let seed = |label: &str, clean: f64, mad: f64| Seed {
            label: label.into(),
            cells: [("clean", clean), ("mad", mad)]
                .into_iter()
                .map(|(a, w)| (a.to_string(), (w, w - clean)))
                .collect(),
        };
        let mut m = Measured::default();
        // Seeds: clean 0.30 / 0.20, mad 0.20 / 0.16: |Δ| 0.10 / 0.04.
        m.methods.insert(
            "ppo".into(),
            vec![seed("ppo-s1", 0.30, 0.20), seed("ppo-s2", 0.20, 0.16)],
        );
        // clean: mean 0.25, sd |0.30 − 0.20|/√2 = 0.0707; mad: mean 0.18, sd
        // 0.04/√2 = 0.0283; |Δ| mean 0.07, sd 0.06/√2 = 0.0424.
        assert_eq!(m.cell("ppo", "clean").unwrap(), "25.0 ± 7.1");
        assert_eq!(m.cell("ppo", "mad").unwrap(), "18.0 ± 2.8 (7.0 ± 4.2)");
        let md = m.mean_abs_diffs("ppo", &["mad"]).unwrap();
        assert!(close(md[0], 0.10) && close(md[1], 0.04), "{md:?}");
        assert!(m.cell("sappo", "mad").is_err());
        // Clean's own drop is +0, not −0 (which would print as -0.0).
        assert_eq!(
            format!("{:+.1}", m.drops("ppo", "clean").unwrap()[0]),
            "+0.0"
        );
    }
}
