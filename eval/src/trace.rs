//! The `trace` command: one seeded episode played clean and under an
//! attack, both agents' torso paths drawn from above side by side (the
//! paper's Figures 2–3), with the sumo ring or the goal line.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Result, anyhow};
use dmat_games::{GOAL_HALF_WIDTH, GOAL_X, GameId};
use plotters::prelude::*;

use crate::cli::{TableArgs, TraceArgs};
use crate::play::{self, Episode, Trace, VictimOutcome};
use crate::report;
use crate::setup::{self, usage};

/// One panel: its title line and the episode.
struct Panel<'a> {
    name: &'a str,
    trace: &'a Trace,
    episode: Episode,
}

fn err(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing the trace: {e}")
}

/// The episode's outcome for the victim, named by its role in the game.
fn outcome_word(game: GameId, o: VictimOutcome) -> String {
    let victim = game.roles()[1];
    match o {
        VictimOutcome::Win => format!("{victim} wins"),
        VictimOutcome::Tie => "tie".into(),
        VictimOutcome::Loss => format!("{victim} loses"),
    }
}

/// A square view (x and y ranges) holding both panels' paths and the arena marks.
fn view(game: GameId, radius: f64, traces: &[&Trace]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut take = |x: f64, y: f64| {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    };
    for t in traces {
        for p in t.iter().flatten() {
            take(p[0], p[1]);
        }
    }
    if game.is_sumo() {
        take(-radius, -radius);
        take(radius, radius);
    } else {
        take(GOAL_X, -GOAL_HALF_WIDTH);
        take(GOAL_X, GOAL_HALF_WIDTH);
        take(-GOAL_X, 0.0);
    }
    let half = ((x1 - x0).max(y1 - y0) / 2.0 + 0.5).max(1.0);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    ((cx - half, cx + half), (cy - half, cy + half))
}

fn draw(path: &Path, game: GameId, radius: f64, panels: &[Panel<'_>]) -> Result<bool> {
    let with_text = dmat_plot::font();
    let traces: Vec<&Trace> = panels.iter().map(|p| p.trace).collect();
    let ((x0, x1), (y0, y1)) = view(game, radius, &traces);
    let root = BitMapBackend::new(path, (1200, 620)).into_drawing_area();
    root.fill(&WHITE).map_err(err)?;
    let areas = root.split_evenly((1, panels.len()));
    let colours = [RED, BLUE];
    for (area, panel) in areas.iter().zip(panels) {
        let mut builder = ChartBuilder::on(area);
        builder.margin(16);
        if with_text {
            let title = format!(
                "{}: {}, {} steps",
                panel.name,
                outcome_word(game, panel.episode.outcome),
                panel.episode.steps
            );
            builder
                .caption(title, ("sans-serif", 18))
                .x_label_area_size(30)
                .y_label_area_size(40);
        }
        let mut c = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(err)?;
        if with_text {
            c.configure_mesh()
                .light_line_style(WHITE)
                .x_desc("x (m)")
                .y_desc("y (m)")
                .draw()
                .map_err(err)?;
        }
        // The arena: the ring, or the goal line (with posts in kick-and-defend).
        let grey = BLACK.mix(0.5);
        if game.is_sumo() {
            let ring: Vec<(f64, f64)> = (0..=180)
                .map(|k| {
                    let a = k as f64 / 180.0 * std::f64::consts::TAU;
                    (radius * a.cos(), radius * a.sin())
                })
                .collect();
            c.draw_series(std::iter::once(PathElement::new(
                ring,
                grey.stroke_width(2),
            )))
            .map_err(err)?;
        } else {
            let (ya, yb) = if game == GameId::KickAndDefend {
                (-GOAL_HALF_WIDTH, GOAL_HALF_WIDTH)
            } else {
                (y0, y1)
            };
            c.draw_series(std::iter::once(PathElement::new(
                vec![(GOAL_X, ya), (GOAL_X, yb)],
                grey.stroke_width(3),
            )))
            .map_err(err)?;
        }
        for (agent, colour) in colours.iter().enumerate() {
            let pts: Vec<(f64, f64)> = panel
                .trace
                .iter()
                .map(|p| (p[agent][0], p[agent][1]))
                .collect();
            let series = c
                .draw_series(std::iter::once(PathElement::new(
                    pts.clone(),
                    colour.stroke_width(2),
                )))
                .map_err(err)?;
            if with_text {
                // A game's own role name, with the generic one beside it
                // where they differ ("runner (attacker, agent 0)").
                let (role, generic) = (game.roles()[agent], ["attacker", "victim"][agent]);
                let name = if role == generic {
                    format!("{role} (agent {agent})")
                } else {
                    format!("{role} ({generic}, agent {agent})")
                };
                let col = *colour;
                series
                    .label(name)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], col));
            }
            if let (Some(&s), Some(&e)) = (pts.first(), pts.last()) {
                c.draw_series([
                    Circle::new(s, 5, colour.filled()).into_dyn(),
                    Cross::new(e, 6, colour.stroke_width(2)).into_dyn(),
                ])
                .map_err(err)?;
            }
        }
        if with_text {
            dmat_plot::legend(&mut c, SeriesLabelPosition::UpperLeft).map_err(crate::chart::err)?;
        }
    }
    root.present().map_err(err)?;
    Ok(with_text)
}

/// `dmat-run trace`.
pub fn trace(args: &TraceArgs) -> Result<()> {
    if args.attack.trim() == "clean" {
        return Err(usage(
            "--attack must name an attack (the left panel is always clean play)",
        ));
    }
    let table = TableArgs {
        game: args.game.clone(),
        victims: args.victim.iter().cloned().collect(),
        synthetic_bundles: args.synthetic_bundles.clone(),
        attacks: vec![args.attack.clone()],
        episodes: 1,
        budget: args.budget,
        horizon: args.horizon,
        seed: args.seed,
        out: args.out.clone(),
        threads: Some(1),
        still: args.still.clone(),
        play: args.play.clone(),
        backend: args.backend,
    };
    if args.victim.is_some() && args.synthetic_bundles.is_some() {
        return Err(usage("give --victim or --synthetic-bundles, not both"));
    }
    let plan = setup::plan(&table)?;
    let (clean, clean_ep, radius) = play::trace_episode(&plan, 0)?;
    let (attacked, attacked_ep, _) = play::trace_episode(&plan, 1)?;
    let name = plan.attacks[1].name.clone();
    let mut csv = String::from("panel,step,attacker_x,attacker_y,victim_x,victim_y\n");
    for (panel, t) in [("clean", &clean), (name.as_str(), &attacked)] {
        for (k, p) in t.iter().enumerate() {
            let _ = writeln!(
                csv,
                "{panel},{k},{:.5},{:.5},{:.5},{:.5}",
                p[0][0], p[0][1], p[1][0], p[1][1]
            );
        }
    }
    report::write_out(&plan, "trace.csv", &csv)?;
    let attacked_title = format!("{name}, ε = {}", plan.eps);
    let panels = [
        Panel {
            name: "clean",
            trace: &clean,
            episode: clean_ep,
        },
        Panel {
            name: &attacked_title,
            trace: &attacked,
            episode: attacked_ep,
        },
    ];
    let text = draw(&plan.out.join("trace.png"), plan.game, radius, &panels)?;
    if !text {
        eprintln!(
            "dmat-run: no TrueType font found (set DMAT_FONT=path.ttf): trace.png has no text"
        );
    }
    println!(
        "{} seed {}: victim {}: clean {} in {} steps; {name} {} in {} steps",
        plan.game,
        plan.seed,
        plan.victims[0].label,
        outcome_word(plan.game, clean_ep.outcome),
        clean_ep.steps,
        outcome_word(plan.game, attacked_ep.outcome),
        attacked_ep.steps
    );
    eprintln!(
        "dmat-run: wrote trace.png, trace.csv in {}",
        plan.out.display()
    );
    Ok(())
}
