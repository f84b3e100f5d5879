# Do the scenarios behave as in the paper? Straight +X pulls over a participant list, and the
# oracle: `hmpc check-scenarios [PARTICIPANTS] [--recipe recipes/check_scenarios.yaml]`.
# The positional PARTICIPANTS and the flags (--list, --scenarios, --count, --jitter-repeats,
# --oracle, --horizons, --oracle-steps, --out) set the keys of the same names; --set KEY=VALUE
# here is a simulator override (hmpc.envs.DressingConfig keys, e.g. garment.friction=0.5).
participants: recipes/participants.yaml
list: evaluation               # which participant list of the file
scenarios: [catch, full_arm]
count: null                    # null: every participant of the list; n: the first n
jitter_repeats: 0              # n more pulls per participant with Table I's fist jitter
oracle: false                  # also run the oracle at each of `horizons`
horizons: [1, 20]              # env steps (0.01 and 0.2 s)
mpc: recipes/mpc_paper.yaml    # the oracle's cost and candidates: the paper's J (issue 26)
oracle_steps: 1500             # 15 s per oracle trial at most
out: outputs/scenario_check.json
