//! `InstanceArgs`: how every instance-consuming subcommand names its instance.

use std::path::PathBuf;

use clap::Args;
use eph::instance::Source;
use eph::{Error, Result};

/// Exactly one of `--scen FILE [--agents N] [--map FILE]` or `--instances FILE --index K`.
#[derive(Args, Debug, Clone, Default)]
#[group(skip)]
pub struct InstanceArgs {
    /// MovingAI .scen file (its map is looked up next to it unless --map is given).
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "instances",
        required_unless_present = "instances"
    )]
    pub scen: Option<PathBuf>,
    /// Take the first N agents (lines) of the scen file [default: all].
    #[arg(
        long,
        value_name = "N",
        requires = "scen",
        conflicts_with = "instances"
    )]
    pub agents: Option<usize>,
    /// The .map file to use instead of the one the scen names.
    #[arg(
        long,
        value_name = "FILE",
        requires = "scen",
        conflicts_with = "instances"
    )]
    pub map: Option<PathBuf>,
    /// EPH test-set JSON file.
    #[arg(long, value_name = "FILE", requires = "index")]
    pub instances: Option<PathBuf>,
    /// 0-based index of the instance in the --instances file.
    #[arg(
        long,
        value_name = "K",
        requires = "instances",
        conflicts_with = "scen"
    )]
    pub index: Option<usize>,
}

impl InstanceArgs {
    /// The instance source these arguments name (clap enforces the same rules; this check also
    /// covers arguments built in code).
    pub fn source(&self) -> Result<Source> {
        let fix = "pass either --scen FILE [--agents N] [--map FILE] or --instances FILE --index K";
        match (&self.scen, &self.instances) {
            (Some(path), None) if self.index.is_none() => Ok(Source::Scen {
                path: path.clone(),
                agents: self.agents,
                map: self.map.clone(),
            }),
            (None, Some(path)) if self.agents.is_none() && self.map.is_none() => match self.index {
                Some(index) => Ok(Source::TestSet {
                    path: path.clone(),
                    index,
                }),
                None => Err(Error::usage("--instances needs --index K", fix)),
            },
            (Some(_), Some(_)) => Err(Error::usage(
                "--scen and --instances cannot be used together",
                fix,
            )),
            (None, None) => Err(Error::usage("no instance given", fix)),
            _ => Err(Error::usage(
                "--agents/--map belong to --scen and --index to --instances",
                fix,
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converts_to_source() {
        let a = InstanceArgs {
            scen: Some("a.scen".into()),
            agents: Some(3),
            ..Default::default()
        };
        assert_eq!(
            a.source().unwrap(),
            Source::Scen {
                path: "a.scen".into(),
                agents: Some(3),
                map: None
            }
        );
        let t = InstanceArgs {
            instances: Some("t.json".into()),
            index: Some(4),
            ..Default::default()
        };
        assert_eq!(
            t.source().unwrap(),
            Source::TestSet {
                path: "t.json".into(),
                index: 4
            }
        );
        assert!(InstanceArgs::default().source().is_err());
        let both = InstanceArgs {
            scen: Some("a".into()),
            instances: Some("b".into()),
            index: Some(0),
            ..Default::default()
        };
        assert!(both.source().unwrap_err().to_string().contains("together"));
        let no_index = InstanceArgs {
            instances: Some("b".into()),
            ..Default::default()
        };
        assert!(no_index
            .source()
            .unwrap_err()
            .to_string()
            .contains("--index"));
    }
}
