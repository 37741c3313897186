//! Prints a game's MJCF, as the games crate composes it: the model a
//! simulator of one's own can load (e.g. with MuJoCo's Python bindings).
//!
//! `cargo run -p dmat-games --example mjcf -- sumo-ants > sumo-ants.xml`

use dmat_games::model::game_xml;
use dmat_games::{GameId, Integrator};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "sumo-ants".into());
    let id: GameId = name.parse()?;
    print!("{}", game_xml(id, Integrator::default()));
    Ok(())
}
