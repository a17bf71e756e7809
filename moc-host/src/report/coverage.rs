//! Coverage maps: where over the goal space each method's agent succeeds at its last
//! evaluation (GoalGAN's figures). Read from every finished run's `eval-episodes.jsonl`; the
//! first two goal coordinates are drawn (an n-dimensional goal is projected, which the caption
//! says).

use super::figures::Figures;
use super::plots::{self, CoveragePoint};
use super::{Merged, analysis};
use crate::train::EvalEpisode;

/// The episodes of a run's last evaluation (the one at its largest `env_steps`).
pub fn last_evaluation(episodes: &[EvalEpisode]) -> Vec<&EvalEpisode> {
    let Some(last) = episodes.iter().map(|e| e.env_steps).max() else {
        return vec![];
    };
    episodes.iter().filter(|e| e.env_steps == last).collect()
}

/// What a task's evaluation varies, and so what its coverage maps are drawn over.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MapOver {
    /// The goals (GoalGAN's coverage: point-nd, point-maze).
    Goals,
    /// The initial states (a start curriculum's coverage: the goal is fixed).
    Starts,
}

impl MapOver {
    fn coordinates(self, e: &EvalEpisode) -> Option<&Vec<f32>> {
        match self {
            MapOver::Goals => e.goal.as_ref(),
            MapOver::Starts => e.initial_state.as_ref(),
        }
        .filter(|v| v.len() >= 2)
    }

    /// One of them, as the map's axes name it.
    fn singular(self) -> &'static str {
        match self {
            MapOver::Goals => "goal",
            MapOver::Starts => "start",
        }
    }

    fn noun(self) -> &'static str {
        match self {
            MapOver::Goals => "goals",
            MapOver::Starts => "starts",
        }
    }
}

/// The goals when the evaluation episodes' goals differ, else the starts when those differ,
/// else nothing to map (one evaluation context: a single point says nothing).
pub fn map_over<'a>(episodes: impl Iterator<Item = &'a EvalEpisode> + Clone) -> Option<MapOver> {
    let varies = |over: MapOver| {
        let mut values = episodes.clone().filter_map(|e| over.coordinates(e));
        let first = values.next();
        first.is_some_and(|f| values.any(|v| v != f))
    };
    [MapOver::Goals, MapOver::Starts]
        .into_iter()
        .find(|&o| varies(o))
}

/// The `### Coverage` section of `task`: one map per method over what the evaluation varies
/// ([`map_over`]: its goals, else its starts; a figure that fails goes to `figures.errors`);
/// empty when there is nothing to map.
pub fn section(merged: &Merged, task: &str, figures: &mut Figures, stem: &str) -> String {
    let mut md = String::new();
    let layout = merged
        .runs
        .values()
        .filter(|r| r.plan.task == task)
        .find_map(|r| r.env.as_ref().and_then(|e| e.layout.clone()));
    let last: Vec<(&str, Vec<&EvalEpisode>)> = merged
        .sweep
        .methods
        .iter()
        .flat_map(|m| {
            let runs = analysis::finished(merged, task, m);
            runs.into_iter()
                .map(move |r| (m.as_str(), last_evaluation(&r.eval_episodes)))
        })
        .collect();
    let Some(over) = map_over(last.iter().flat_map(|(_, eps)| eps.iter().copied())) else {
        return md;
    };
    let mut dim = 0;
    for m in &merged.sweep.methods {
        let runs = last.iter().filter(|(name, _)| name == m).count();
        let points: Vec<CoveragePoint> = last
            .iter()
            .filter(|(name, _)| name == m)
            .flat_map(|(_, eps)| eps.iter())
            .filter_map(|e| {
                let g = over.coordinates(e)?;
                dim = dim.max(g.len());
                Some(CoveragePoint {
                    x: g[0] as f64,
                    y: g[1] as f64,
                    success: e.success,
                })
            })
            .collect();
        if points.is_empty() {
            continue;
        }
        let solved = points.iter().filter(|p| p.success).count();
        let name = format!("{stem}-{}-coverage", crate::rundir::plan::sanitize(m));
        let title = format!(
            "{task}: {m}: last evaluation, {} {} of {runs} runs, {solved} solved ({:.2})",
            points.len(),
            over.noun(),
            solved as f64 / points.len() as f64
        );
        let drawn = plots::coverage(
            figures.out(&name),
            &title,
            over.singular(),
            layout.as_ref(),
            &points,
        );
        figures.link(&mut md, &name, &format!("coverage of {m}"), drawn);
    }
    if md.is_empty() {
        return md;
    }
    let noun = over.noun();
    let projected = if dim > 2 {
        format!(
            " The {noun} have {dim} coordinates; the maps show the first two, so a failure can \
             sit over a success that differs in the others."
        )
    } else {
        String::new()
    };
    let head = format!(
        "### Coverage\n\nThe {noun} of the last evaluation of every finished seed (the env's \
         evaluation distribution), solved or not.{projected}\n\n"
    );
    head + &md
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(env_steps: u64, episode: usize, success: bool) -> EvalEpisode {
        EvalEpisode {
            env_steps,
            episode,
            goal: Some(vec![episode as f32, 0.0]),
            initial_state: None,
            success,
            fractional_success: success as u8 as f32,
            episode_return: 0.0,
        }
    }

    #[test]
    fn the_last_evaluation_is_the_one_at_the_most_env_steps() {
        let eps = vec![
            ep(0, 0, false),
            ep(0, 1, false),
            ep(500, 0, true),
            ep(500, 1, false),
        ];
        let last = last_evaluation(&eps);
        assert_eq!(last.len(), 2);
        assert!(last.iter().all(|e| e.env_steps == 500));
        assert_eq!(last.iter().filter(|e| e.success).count(), 1);
        assert!(last_evaluation(&[]).is_empty());
    }

    #[test]
    fn maps_go_over_the_goals_when_they_vary_else_the_starts_else_nowhere() {
        let with = |goal: [f32; 2], start: [f32; 2]| EvalEpisode {
            goal: Some(goal.to_vec()),
            initial_state: Some(start.to_vec()),
            ..ep(0, 0, true)
        };
        let goals = [with([0.0, 1.0], [0.0, 0.0]), with([2.0, 1.0], [0.0, 0.0])];
        assert_eq!(map_over(goals.iter()), Some(MapOver::Goals));
        // A fixed goal (the start-curriculum maze): the starts.
        let starts = [with([4.0, 4.0], [0.0, 0.0]), with([4.0, 4.0], [1.0, 0.5])];
        assert_eq!(map_over(starts.iter()), Some(MapOver::Starts));
        let no_goal = [
            EvalEpisode {
                goal: None,
                ..starts[0].clone()
            },
            EvalEpisode {
                goal: None,
                ..starts[1].clone()
            },
        ];
        assert_eq!(map_over(no_goal.iter()), Some(MapOver::Starts));
        // One evaluation context (the gate's target): nothing to map.
        let fixed = [with([2.5, 0.5], [0.0, 3.0]), with([2.5, 0.5], [0.0, 3.0])];
        assert_eq!(map_over(fixed.iter()), None);
        assert_eq!(map_over([].iter()), None);
    }
}
