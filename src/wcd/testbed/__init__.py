"""The branch-outcome testbed: a fixed set of decision states where every candidate was executed
and finished by the base policy, stored once, so that any selection rule is scored offline.

    wcd testbed build --out runs/testbed --testbed.split tune --workers 2    # minutes to hours
    wcd testbed score runs/testbed                                          # seconds

- `wcd.testbed.config`: `TestbedConfig` (tasks, scenes, episodes, branch steps, seeds);
- `wcd.testbed.build`: running the base policy, branching at the chosen steps, the files;
- `wcd.testbed.store`: reading the states back (`State`);
- `wcd.testbed.signals`: candidate scores computed from a state's stored latents;
- `wcd.testbed.score`: every rule's picks against the branches' outcomes.
"""
