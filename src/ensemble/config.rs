//! Ensemble members: which inference strategies one rollout uses, and the reference's presets.

use serde::{Serialize, Serializer};

use crate::error::{Error, Result};
use crate::strategies::astar::AgentObstacles;

/// One ensemble member (the reference's 5-tuple
/// `(use_stepinfer_method, astar_type, active_agent_radius, use_aep, aep_astar_type)`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MemberConfig {
    /// `false`: greedy actions through the plain DHC-style step (member 0); the other fields are
    /// then ignored, as in the reference.
    pub step_infer: bool,
    /// Hybrid expert guidance and its A* type (None = off).
    pub guidance: Option<AgentObstacles>,
    /// ρ: half-side of the square in which a live agent disables guidance.
    pub radius: u32,
    /// The advanced escape policy and the A* type it plans with (None = off).
    pub escape: Option<AgentObstacles>,
}

impl MemberConfig {
    /// Member 0 of both reference ensembles.
    pub const PLAIN: MemberConfig = MemberConfig {
        step_infer: false,
        guidance: None,
        radius: 0,
        escape: None,
    };

    pub const fn infer(
        guidance: Option<AgentObstacles>,
        radius: u32,
        escape: Option<AgentObstacles>,
    ) -> MemberConfig {
        MemberConfig {
            step_infer: true,
            guidance,
            radius,
            escape,
        }
    }

    /// The reference's tuple, e.g. `(True, 2, 4, True, 2)`.
    pub fn reference_tuple(&self) -> String {
        let t = |k: Option<AgentObstacles>| {
            k.map_or("None".to_string(), |k| k.reference_type().to_string())
        };
        if !self.step_infer {
            return "(False, None, None, False, None)".into();
        }
        format!(
            "(True, {}, {}, {}, {})",
            t(self.guidance),
            self.radius,
            if self.escape.is_some() {
                "True"
            } else {
                "False"
            },
            t(self.escape)
        )
    }

    /// A short human name in the paper's words, e.g. `A*2 rho=4 + AEP(A*2)`.
    pub fn name(&self) -> String {
        if !self.step_infer {
            return "greedy + plain step".into();
        }
        let mut s = match self.guidance {
            Some(k) => format!("{} rho={}", paper_name(k), self.radius),
            None => "no guidance".into(),
        };
        if let Some(k) = self.escape {
            s.push_str(&format!(" + AEP({})", paper_name(k)));
        }
        s
    }
}

/// The paper's names: A*1 (all agents are obstacles), A*2 (agents on their goals), A*0 (none).
pub fn paper_name(k: AgentObstacles) -> &'static str {
    match k {
        AgentObstacles::All => "A*1",
        AgentObstacles::OnGoal => "A*2",
        AgentObstacles::None => "A*0",
    }
}

impl Serialize for MemberConfig {
    /// Serialised with the reference's field names, so results line up with its configs.
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let t = |k: Option<AgentObstacles>| k.map(|k| k.reference_type());
        let mut st = s.serialize_struct("MemberConfig", 6)?;
        st.serialize_field("use_stepinfer_method", &self.step_infer)?;
        st.serialize_field("astar_type", &t(self.guidance).filter(|_| self.step_infer))?;
        st.serialize_field(
            "active_agent_radius",
            &Some(self.radius).filter(|_| self.step_infer),
        )?;
        st.serialize_field("use_aep", &(self.step_infer && self.escape.is_some()))?;
        st.serialize_field(
            "aep_astar_type",
            &t(self.escape).filter(|_| self.step_infer),
        )?;
        st.serialize_field("name", &self.name())?;
        st.end()
    }
}

/// The reference's two shipped ensembles.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// configs/eph.py: 22 members, used for random maps.
    EphRandom,
    /// configs/eph-sacha.py: 15 members, used for den312d and warehouse.
    EphStructured,
}

impl Preset {
    pub fn members(self) -> Vec<MemberConfig> {
        use AgentObstacles::{All as A1, None as A0, OnGoal as A2};
        let m = MemberConfig::infer;
        match self {
            Preset::EphRandom => {
                let mut v = vec![MemberConfig::PLAIN, m(None, 4, None)];
                for k in [A1, A2] {
                    for r in 2..=5 {
                        v.push(m(Some(k), r, None));
                    }
                }
                for k in [A1, A2, A0] {
                    for r in 2..=5 {
                        v.push(m(Some(k), r, Some(k)));
                    }
                }
                v
            }
            Preset::EphStructured => {
                let mut v = vec![MemberConfig::PLAIN, m(None, 4, None)];
                for k in [A1, A2] {
                    for r in 3..=4 {
                        v.push(m(Some(k), r, None));
                    }
                }
                for k in [A1, A2, A0] {
                    v.push(m(None, 4, Some(k)));
                }
                for k in [A1, A2, A0] {
                    for r in 3..=4 {
                        v.push(m(Some(k), r, Some(k)));
                    }
                }
                v
            }
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Preset::EphRandom => "eph-random",
            Preset::EphStructured => "eph-structured",
        }
    }
}

/// Whether grid members use the escape policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum AepChoice {
    On,
    Off,
    Both,
}

/// A τ × ρ grid in the paper's wording: τ ∈ {0, 1, 2} names A*0/A*1/A*2. Each member guides with
/// A*τ and, with AEP, escapes with the same A*τ; member order is τ, then ρ, then AEP off before on.
pub fn tau_rho_grid(taus: &[u32], rhos: &[u32], aep: AepChoice) -> Result<Vec<MemberConfig>> {
    if taus.is_empty() || rhos.is_empty() {
        return Err(Error::usage(
            "--tau and --rho need at least one value each",
            "give e.g. `--tau 0,1,2 --rho 3,4`",
        ));
    }
    let mut out = Vec::new();
    for &t in taus {
        let k = match t {
            0 => AgentObstacles::None,
            1 => AgentObstacles::All,
            2 => AgentObstacles::OnGoal,
            _ => return Err(Error::usage(
                format!("--tau {t} is not an A* type"),
                "tau is 0 (A*0: no agents), 1 (A*1: all agents) or 2 (A*2: agents on their goals)",
            )),
        };
        for &r in rhos {
            if r == 0 || r > 64 {
                return Err(Error::usage(
                    format!("--rho {r} is out of range"),
                    "rho is a radius in cells, 1..=64 (the paper uses 2..5)",
                ));
            }
            let escapes: &[bool] = match aep {
                AepChoice::On => &[true],
                AepChoice::Off => &[false],
                AepChoice::Both => &[false, true],
            };
            for &e in escapes {
                out.push(MemberConfig::infer(Some(k), r, e.then_some(k)));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_match_the_reference_tables() {
        let r = Preset::EphRandom.members();
        assert_eq!(r.len(), 22);
        assert_eq!(r[0].reference_tuple(), "(False, None, None, False, None)");
        assert_eq!(r[1].reference_tuple(), "(True, None, 4, False, None)");
        assert_eq!(r[9].reference_tuple(), "(True, 2, 5, False, None)");
        assert_eq!(r[13].reference_tuple(), "(True, 1, 5, True, 1)");
        assert_eq!(r[18].reference_tuple(), "(True, 3, 2, True, 3)");
        assert_eq!(r[21].reference_tuple(), "(True, 3, 5, True, 3)");
        let s = Preset::EphStructured.members();
        assert_eq!(s.len(), 15);
        assert_eq!(s[5].reference_tuple(), "(True, 2, 4, False, None)");
        assert_eq!(s[8].reference_tuple(), "(True, None, 4, True, 3)");
        assert_eq!(s[14].reference_tuple(), "(True, 3, 4, True, 3)");
    }

    #[test]
    fn grid_uses_paper_numbering() {
        let g = tau_rho_grid(&[0, 2], &[3], AepChoice::Both).unwrap();
        assert_eq!(g.len(), 4);
        assert_eq!(g[0].reference_tuple(), "(True, 3, 3, False, None)");
        assert_eq!(g[3].reference_tuple(), "(True, 2, 3, True, 2)");
        assert!(tau_rho_grid(&[3], &[3], AepChoice::On).is_err());
    }
}
