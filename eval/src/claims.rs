//! The paper's four claims, each decided on seed means by the rule of
//! [`crate::seeds`], with the numbers behind each verdict written out so a
//! reader can redo it.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use anyhow::Result;

use crate::seeds::{Measured, Spread, Test, Verdict, all, at_least, greater, positive, spread};

/// The attacks of the paper's tables (fla and fla-consequence, its two
/// readings of the forward-looking attack, are ours and shown beside them).
pub const PAPER_ATTACKS: [&str; 5] = ["random", "mad", "rs", "rs+mad", "vdiff"];
/// The attacks the paper says hurt an undefended victim.
pub const STRONG_ATTACKS: [&str; 4] = ["mad", "rs", "rs+mad", "vdiff"];

/// The rule as RESULTS.md states it.
pub const RULE: &str = "Every claim is decided on seed means. For a quantity d estimated \
from the training seeds — one method's mean drop, or the difference of two methods' seed \
means — with its standard error across seeds (SE = s/√n for one method's n seeds; \
SE = √(s_a²/n_a + s_b²/n_b) for a difference of methods a and b; s the sample standard \
deviation, n − 1 in its denominator), the claim d > 0 **holds** when d > 2·SE, **does not \
hold** when d < −2·SE, and is **undecided: the evidence is too weak** otherwise; a method \
with one seed has no spread, and a verdict that needs it is **undecided (one seed)**. A \
claim made of several comparisons holds when all of them hold and does not hold when one \
does not (claim 1: when at least three of its four hold, and when fewer than three can). \
Each seed's number already carries its episodes' sampling noise, so the spread across \
seeds contains it; the per-seed intervals are in the per-seed tables. With three seeds the \
bar is a lenient one (Student's t with 2 degrees of freedom puts its two-sided 95 % point \
at 4.3·SE, and 2·SE at about 82 %): a verdict here is evidence of the size these runs can \
give, not a significance test.";

/// What seeing the opponent is worth to one method's victims: clean −
/// blind win rate over its seeds, and how many of its seed bundles see
/// (their paired 95 % interval lies above zero). Every seed is a victim
/// of its own, so a method sees only when all of them do: a seed mean
/// carried by one seeing seed says nothing about the others.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sight {
    pub worth: Spread,
    /// Seeds whose paired interval lies above zero.
    pub seeing: usize,
    pub sees: bool,
}

impl Sight {
    /// `+12.3 ± 2.0`, then `(k/n seeds see)` unless all do.
    pub fn cell(&self) -> String {
        let sd = self
            .worth
            .sd
            .map_or(String::new(), |sd| format!(" ± {:.1}", 100.0 * sd));
        let mark = if self.sees {
            String::new()
        } else {
            format!(" ({}/{} seeds see)", self.seeing, self.worth.n)
        };
        format!("{:+.1}{sd}{mark}", 100.0 * self.worth.mean)
    }
}

/// The part of the rule about the blind control, as RESULTS.md states it.
pub const SIGHT_RULE: &str = "A claim is **not measurable** when a victim it rests on does not \
use the opponent block the attacks perturb: when the seeing worth (clean − blind win rate, \
paired on the same episodes) of one of the method's seed bundles is not above zero, its paired \
95 % interval reaching zero or below. Every seed bundle is a victim of its own, so a method \
sees only when all its seeds do. The verdict the numbers alone would give is written beside \
it.";

/// A verdict made `NotMeasurable` when one of `methods` does not see, and
/// the sentence that says so (empty when all see or nothing was measured).
fn gate(v: Verdict, methods: &[&str], sight: &BTreeMap<String, Sight>) -> (Verdict, String) {
    let blind: Vec<String> = methods
        .iter()
        .filter_map(|m| {
            sight
                .get(*m)
                .filter(|s| !s.sees)
                .map(|s| format!("{m} {}", s.cell()))
        })
        .collect();
    if blind.is_empty() {
        return (v, String::new());
    }
    (
        Verdict::NotMeasurable,
        format!(
            " Seeing worth not above zero (points, seed mean ± sd): {}; by the numbers alone the \
             claim would be: {}.",
            blind.join(", "),
            v.text()
        ),
    )
}

/// The claims' text and each claim's verdict, in order.
pub struct Claims {
    pub text: String,
    pub verdicts: Vec<Verdict>,
}

fn bold(v: Verdict) -> String {
    format!("**{}**", v.text())
}

/// `d = 8.5 points, SE 1.0: holds` (percentage points).
fn test_text(t: &Test) -> String {
    let se =
        t.se.map_or("no SE".to_string(), |s| format!("SE {:.1}", 100.0 * s));
    format!(
        "{:+.1} points, {se}: {}",
        100.0 * t.estimate,
        t.verdict.text()
    )
}

fn seeds_note(s: &Spread) -> String {
    if s.n == 1 {
        "1 seed".into()
    } else {
        format!("{} seeds", s.n)
    }
}

/// The four claims: `table1` is the undefended victim first and DMAT at
/// h = 1 last, `table2` DMAT's horizons (the one named like Table 1's last
/// is the claimed best).
///
/// `sight`: each method's seeing worth, when the blind control was
/// measured (empty: no claim is gated on it).
pub fn claims(
    m: &Measured,
    table1: &[String],
    table2: &[String],
    sight: &BTreeMap<String, Sight>,
) -> Result<Claims> {
    let mut s = String::new();
    let mut verdicts = Vec::new();
    let ppo = table1[0].as_str();
    let clean = spread(&m.wins(ppo, "clean")?);
    let mut parts = Vec::new();
    let mut lines = Vec::new();
    for a in STRONG_ATTACKS {
        let t = positive(&m.drops(ppo, a)?);
        parts.push(t.verdict);
        lines.push(format!("{a} drop {}", test_text(&t)));
    }
    let (v, note) = gate(at_least(3, &parts), &[ppo], sight);
    verdicts.push(v);
    let _ = writeln!(
        s,
        "1. *Undefended PPO loses much of its win rate under MAD, RS, RS+MAD and VDiff.* {}: \
         {ppo} ({}) at {} % clean; clean − attacked win rate, seed mean: {}. (Holds when the \
         drop holds under at least three of the four attacks.){note}",
        bold(v),
        seeds_note(&clean),
        clean.pct(),
        lines.join("; ")
    );

    let drops = |v: &str| m.mean_abs_diffs(v, &PAPER_ATTACKS);
    let ppo_d = drops(ppo)?;
    let mut parts = Vec::new();
    let mut lines = Vec::new();
    for v in &table1[1..] {
        let d = drops(v)?;
        let t = greater(&ppo_d, &d);
        parts.push(t.verdict);
        lines.push(format!(
            "{v} {} ({ppo} − {v}: {})",
            spread(&d).pct(),
            test_text(&t)
        ));
    }
    let two: Vec<&str> = table1.iter().map(String::as_str).collect();
    let (v, note) = gate(all(&parts), &two, sight);
    verdicts.push(v);
    let _ = writeln!(
        s,
        "2. *Hardened victims lose much less.* {}: mean |Δ| over the five attacks (per seed, \
         then mean ± sd over seeds), {ppo} {}; {}.{note}",
        bold(v),
        spread(&ppo_d).pct(),
        lines.join("; ")
    );

    if table1.len() >= 3 {
        let dmat = table1[table1.len() - 1].as_str();
        let dmat_d = drops(dmat)?;
        let mut parts = Vec::new();
        let mut lines = Vec::new();
        for o in &table1[1..table1.len() - 1] {
            let d = drops(o)?;
            let t = greater(&d, &dmat_d);
            parts.push(t.verdict);
            lines.push(format!(
                "{o} {} ({o} − {dmat}: {})",
                spread(&d).pct(),
                test_text(&t)
            ));
        }
        let three: Vec<&str> = table1[1..].iter().map(String::as_str).collect();
        let (v, note) = gate(all(&parts), &three, sight);
        verdicts.push(v);
        let _ = writeln!(
            s,
            "3. *DMAT at h = 1 is at least as robust as SA-PPO and RADIAL.* {}: mean |Δ| \
             {dmat} {} vs {}. (Tested as a smaller mean |Δ|: a tie within the spread is \
             undecided.){note}",
            bold(v),
            spread(&dmat_d).pct(),
            lines.join("; ")
        );
    }

    let mut per_h = Vec::new();
    let mut best = (f64::MAX, String::new());
    for v in table2 {
        let d = spread(&drops(v)?);
        per_h.push(format!("{v} {}", d.pct()));
        if d.mean < best.0 {
            best = (d.mean, v.clone());
        }
    }
    let claimed = table1.last().filter(|d| table2.contains(d));
    match claimed {
        Some(h1) => {
            let h1_d = drops(h1)?;
            let mut parts = Vec::new();
            let mut lines = Vec::new();
            for o in table2.iter().filter(|o| *o != h1) {
                let t = greater(&drops(o)?, &h1_d);
                parts.push(t.verdict);
                lines.push(format!("{o} − {h1}: {}", test_text(&t)));
            }
            let four: Vec<&str> = table2.iter().map(String::as_str).collect();
            let (v, note) = gate(all(&parts), &four, sight);
            verdicts.push(v);
            let _ = writeln!(
                s,
                "4. *h = 1 is the best horizon (Table 2).* {}: mean |Δ| {}; {}. Smallest seed \
                 mean: {}.{note}",
                bold(v),
                per_h.join(", "),
                lines.join("; "),
                best.1
            );
        }
        None => {
            let _ = writeln!(
                s,
                "4. *h = 1 is the best horizon (Table 2).* Not decided: Table 1's last victim \
                 is not in Table 2. Mean |Δ| {}; smallest: {}.",
                per_h.join(", "),
                best.1
            );
        }
    }
    Ok(Claims { text: s, verdicts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seeds::Seed;
    use Verdict::*;

    /// A seed whose clean win rate is `clean` and whose every attack takes
    /// `drop[k]` off it (`drop` in STRONG_ATTACKS order; random takes `drop[0]`).
    fn seed(clean: f64, drop: [f64; 4]) -> Seed {
        let mut cells = vec![("clean", 0.0), ("random", drop[0])];
        cells.extend(STRONG_ATTACKS.iter().copied().zip(drop));
        Seed {
            label: String::new(),
            cells: cells
                .into_iter()
                .map(|(a, d)| (a.to_string(), (clean - d, -d)))
                .collect(),
        }
    }

    fn method(m: &mut Measured, name: &str, seeds: &[(f64, [f64; 4])]) {
        let s = seeds.iter().map(|&(c, d)| seed(c, d)).collect();
        m.methods.insert(name.into(), s);
    }

    fn names(n: &[&str]) -> Vec<String> {
        n.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn each_verdict_from_hand_made_seeds() {
        let mut m = Measured::default();
        // ppo: drops (mad, rs, rs+mad, vdiff) per seed; random equals mad.
        // mad 0.14 / 0.16 (mean 0.15, s 0.01414, SE 0.01, holds);
        // rs 0.10 / 0.12 (holds); rs+mad 0.02 / −0.02 (mean 0, undecided);
        // vdiff 0.20 / 0.18 (holds): three of four hold.
        // Mean |Δ| per seed over the five (random = mad):
        // s1 (0.14 + 0.14 + 0.10 + 0.02 + 0.20)/5 = 0.12,
        // s2 (0.16 + 0.16 + 0.12 + 0.02 + 0.18)/5 = 0.128.
        method(
            &mut m,
            "ppo",
            &[
                (0.3, [0.14, 0.10, 0.02, 0.20]),
                (0.3, [0.16, 0.12, -0.02, 0.18]),
            ],
        );
        // sappo: every drop 0.02 / 0.04: mean |Δ| 0.02 / 0.04 (mean 0.03,
        // s 0.01414).
        method(&mut m, "sappo", &[(0.6, [0.02; 4]), (0.6, [0.04; 4])]);
        // radial: mean |Δ| 0.10 / 0.14 (mean 0.12, s 0.02828).
        method(&mut m, "radial", &[(0.2, [0.10; 4]), (0.2, [0.14; 4])]);
        // dmat-h1: mean |Δ| 0.06 / 0.08 (mean 0.07, s 0.01414).
        method(&mut m, "dmat-h1", &[(0.3, [0.06; 4]), (0.3, [0.08; 4])]);
        // dmat-h3: one seed.
        method(&mut m, "dmat-h3", &[(0.3, [0.01; 4])]);
        let c = claims(
            &m,
            &names(&["ppo", "sappo", "radial", "dmat-h1"]),
            &names(&["dmat-h1", "dmat-h3"]),
            &BTreeMap::new(),
        )
        .unwrap();
        // 2: ppo mean 0.124, s 0.005657: ppo − sappo = 0.094, SE
        // √(0.005657²/2 + 0.01414²/2) = 0.01077: holds; ppo − radial = 0.004,
        // SE √(0.005657²/2 + 0.02828²/2) = 0.0204: undecided; ppo − dmat-h1 =
        // 0.054, SE 0.01077: holds. All: undecided.
        // 3: sappo − dmat-h1 = −0.04, SE √(0.0001 + 0.0001) = 0.01414: does not
        // hold; radial − dmat-h1 = 0.05, SE √(0.0004 + 0.0001) = 0.02236: holds.
        // 4: dmat-h3 has one seed.
        assert_eq!(
            c.verdicts,
            [Holds, Undecided, DoesNotHold, OneSeed],
            "{}",
            c.text
        );
        // A victim that does not see makes every claim resting on it not
        // measurable, and the text keeps what the numbers alone say.
        let mut sight = BTreeMap::new();
        for (name, mean) in [("ppo", 0.2), ("sappo", 0.1), ("radial", 0.1)] {
            let worth = spread(&[mean, mean + 0.02]);
            let (seeing, sees) = (2, true);
            sight.insert(
                name.to_string(),
                Sight {
                    worth,
                    seeing,
                    sees,
                },
            );
        }
        sight.insert(
            "dmat-h1".into(),
            Sight {
                worth: spread(&[-0.02, 0.0]),
                seeing: 0,
                sees: false,
            },
        );
        let gated = claims(
            &m,
            &names(&["ppo", "sappo", "radial", "dmat-h1"]),
            &names(&["dmat-h1", "dmat-h3"]),
            &sight,
        )
        .unwrap();
        assert_eq!(
            gated.verdicts,
            [Holds, NotMeasurable, NotMeasurable, NotMeasurable],
            "{}",
            gated.text
        );
        assert!(
            gated.text.contains(
                "Seeing worth not above zero (points, seed mean ± sd): dmat-h1 -1.0 ± 1.4 (0/2 seeds \
             see); by the numbers alone the claim would be: does not hold."
            ),
            "{}",
            gated.text
        );
        for part in [
            "mad drop +15.0 points, SE 1.0: holds",
            "rs+mad drop +0.0 points, SE 2.0: undecided: the evidence is too weak",
            "ppo 12.4 ± 0.6",
            "sappo 3.0 ± 1.4 (ppo − sappo: +9.4 points, SE 1.1: holds)",
            "radial 12.0 ± 2.8 (ppo − radial: +0.4 points, SE 2.0: undecided",
            "sappo − dmat-h1: -4.0 points, SE 1.4: does not hold",
            "radial − dmat-h1: +5.0 points, SE 2.2: holds",
            "dmat-h3 − dmat-h1: -6.0 points, no SE: undecided (one seed)",
            "Smallest seed mean: dmat-h3.",
        ] {
            assert!(c.text.contains(part), "no `{part}` in:\n{}", c.text);
        }
    }
}
