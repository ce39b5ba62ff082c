"""Training: the factories that build env, policy, loss and collector from a config, collection,
distributed workers, seeding, checkpoints (resume config, Ctrl-C, cadence; the run's checkpoint files in
``run_checkpoint``), the learner's update phase, what history.json records (``history``), curves,
demonstrations, and trained policies read back."""
