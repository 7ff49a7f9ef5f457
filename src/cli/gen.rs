//! `eph-solve gen random|warehouse`: seeded generators writing `NAME.map` + `NAME.scen` into
//! `--out DIR`, then printing a JSON summary of what was written.

use std::path::{Path, PathBuf};

use clap::{Args, Subcommand};
use eph::instance::generate::{
    random_instance, rooms_instance, warehouse_instance, Generated, RandomParams, RoomsParams,
    WarehouseParams,
};
use eph::{Error, Result};
use serde::Serialize;

#[derive(Args, Debug)]
pub struct GenArgs {
    #[command(subcommand)]
    pub kind: GenKind,
}

#[derive(Subcommand, Debug)]
pub enum GenKind {
    /// Square random map (EPH paper style) reduced to one 4-connected region.
    Random(RandomArgs),
    /// Warehouse: a grid of shelf blocks with aisles inside a free docking border.
    Warehouse(WarehouseArgs),
    /// Rooms and doors with scattered clutter (a game-map-like layout).
    Rooms(RoomsArgs),
}

/// Arguments every generator shares.
#[derive(Args, Debug)]
pub struct CommonArgs {
    /// Number of start/goal pairs (scen lines) to write.
    #[arg(long, value_name = "N")]
    pub agents: usize,
    /// Seed; the same arguments and seed give the same files on every machine.
    #[arg(long, value_name = "S")]
    pub seed: u64,
    /// Output folder (created if missing; existing files of the same name are replaced).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// File stem for NAME.map and NAME.scen [default: built from the parameters and seed].
    #[arg(long, value_name = "NAME")]
    pub name: Option<String>,
}

#[derive(Args, Debug)]
pub struct RandomArgs {
    /// Side L of the L x L map.
    #[arg(long, value_name = "L")]
    pub size: usize,
    /// Obstacle density in [0, 1) [default: drawn from triangular(0, 0.33, 0.5)].
    #[arg(long, value_name = "D")]
    pub density: Option<f64>,
    #[command(flatten)]
    pub common: CommonArgs,
}

#[derive(Args, Debug)]
pub struct WarehouseArgs {
    /// Shelf blocks from top to bottom.
    #[arg(long, value_name = "R", default_value_t = WarehouseParams::default().shelf_rows)]
    pub shelf_rows: usize,
    /// Shelf blocks from left to right.
    #[arg(long, value_name = "C", default_value_t = WarehouseParams::default().shelf_cols)]
    pub shelf_cols: usize,
    /// Height of one shelf block, in cells.
    #[arg(long, value_name = "H", default_value_t = WarehouseParams::default().shelf_height)]
    pub shelf_height: usize,
    /// Width of one shelf block, in cells.
    #[arg(long, value_name = "W", default_value_t = WarehouseParams::default().shelf_width)]
    pub shelf_width: usize,
    /// Free cells between neighbouring shelf blocks.
    #[arg(long, value_name = "A", default_value_t = WarehouseParams::default().aisle)]
    pub aisle: usize,
    /// Width of the free docking border around the shelves (at least 1).
    #[arg(long, value_name = "B", default_value_t = WarehouseParams::default().border)]
    pub border: usize,
    #[command(flatten)]
    pub common: CommonArgs,
}

#[derive(Args, Debug)]
pub struct RoomsArgs {
    /// Map height in cells.
    #[arg(long, value_name = "H")]
    pub height: usize,
    /// Map width in cells.
    #[arg(long, value_name = "W")]
    pub width: usize,
    /// Side of one room including its wall (at least 3).
    #[arg(long, value_name = "R", default_value_t = 8)]
    pub room: usize,
    /// Fraction of free cells turned into scattered obstacles, in [0, 0.5).
    #[arg(long, value_name = "F", default_value_t = 0.05)]
    pub clutter: f64,
    #[command(flatten)]
    pub common: CommonArgs,
}

/// What `gen` prints.
#[derive(Serialize, Debug)]
struct Written {
    map: String,
    scen: String,
    height: usize,
    width: usize,
    free_cells: usize,
    agents: usize,
    /// Obstacle fraction of the written map.
    density: f64,
}

pub fn run(args: &GenArgs) -> Result<()> {
    let (generated, common, default_name) = match &args.kind {
        GenKind::Random(a) => {
            let (g, density) = random_instance(&RandomParams {
                size: a.size,
                density: a.density,
                agents: a.common.agents,
                seed: a.common.seed,
            })?;
            let name = format!("random-{}-d{density:.3}-s{}", a.size, a.common.seed);
            (g, &a.common, name)
        }
        GenKind::Warehouse(a) => {
            let p = WarehouseParams {
                shelf_rows: a.shelf_rows,
                shelf_cols: a.shelf_cols,
                shelf_height: a.shelf_height,
                shelf_width: a.shelf_width,
                aisle: a.aisle,
                border: a.border,
                agents: a.common.agents,
                seed: a.common.seed,
            };
            let g = warehouse_instance(&p)?;
            let name = format!(
                "warehouse-{}x{}-{}x{}-a{}-b{}-s{}",
                p.shelf_rows,
                p.shelf_cols,
                p.shelf_height,
                p.shelf_width,
                p.aisle,
                p.border,
                p.seed
            );
            (g, &a.common, name)
        }
        GenKind::Rooms(a) => {
            let g = rooms_instance(&RoomsParams {
                height: a.height,
                width: a.width,
                room: a.room,
                clutter: a.clutter,
                agents: a.common.agents,
                seed: a.common.seed,
            })?;
            let name = format!(
                "rooms-{}x{}-r{}-c{:.2}-s{}",
                a.height, a.width, a.room, a.clutter, a.common.seed
            );
            (g, &a.common, name)
        }
    };
    let name = common.name.clone().unwrap_or(default_name);
    check_name(&name)?;
    write(&generated, &common.out, &name)
}

fn check_name(name: &str) -> Result<()> {
    let ok = !name.is_empty()
        && name != "."
        && name != ".."
        && !name.contains(['/', '\\'])
        && !name.chars().any(char::is_control);
    if ok {
        Ok(())
    } else {
        Err(Error::usage(
            format!("--name {name:?} is not a plain file stem"),
            "give a name without folders, e.g. --name demo (use --out for the folder)",
        ))
    }
}

fn write(g: &Generated, dir: &Path, name: &str) -> Result<()> {
    let (map, scen) = g.write(dir, name)?;
    super::print_json(&Written {
        map: map.display().to_string(),
        scen: scen.display().to_string(),
        height: g.grid.height(),
        width: g.grid.width(),
        free_cells: g.grid.free_cells(),
        agents: g.starts.len(),
        density: g.density(),
    })
}
