"""Training: the factories that build env, policy, loss and collector from a config, collection,
distributed workers, seeding, checkpoints, curves, demonstrations, and trained policies read back."""
