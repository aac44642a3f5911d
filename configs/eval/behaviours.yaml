# What each behaviour added on top of the paper gives: goalswarm against itself with one behaviour off.
# goalswarm eval --config configs/eval/behaviours.yaml --seeds 10000-10024 --workers 2 --out runs/behaviours
# Same episodes as configs/eval/ablations.yaml (same sampling fields), so goalswarm's rows are identical
# to that run's and the differences are paired. goalswarm_no_memory is in ablations.yaml itself.
baseline: goalswarm
subtasks_per_episode: 5
max_agents: 8
start_radius_m: 1.5
start_min_sep_m: 0.6
start_clearance_m: 0.3
first_goal_min_geodesic_m: 1.5
sitl:
  render_threads: 1            # two worker processes on two cores
dev_seeds: {first: 0, last: 999}              # tune here
val_unseen_seeds: {first: 10000, last: 10024}  # report here; nobody tunes on these
configs:
  goalswarm:              {strategy: goalswarm, n_agents: 2}
  goalswarm_no_handoff:   {strategy: goalswarm, n_agents: 2, overrides: {bidding: {goal_handoff: false}}}     # yield to any nearer peer, announce only when exploiting
  goalswarm_no_search:    {strategy: goalswarm, n_agents: 2, overrides: {agent: {search_when_no_frontiers: false}}}  # hover when frontiers run out
  goalswarm_no_check:     {strategy: goalswarm, n_agents: 2, overrides: {verify: {enabled: false}}}  # STOP on arrival, no second look (2026-12-18)
  goalswarm_no_lookaround: {strategy: goalswarm, n_agents: 2, overrides: {agent: {lookaround_ticks: 0}}}  # leave at once (2026-12-18)
  goalswarm_old_safety:   {strategy: goalswarm, n_agents: 2, overrides: {safety: {clearance_m: 0.10, map_near_m: 0.0, guide_angle_deg: 0.0}}}  # the filter before the second contact round
