# The collector group (python recipes/train_sac.py collector=<name>): sync (collect, then update) or async (a
# worker collects the next batch during the update). Each option is this file with another `mode`.
total_frames: 50000   # env steps of the whole run, a multiple of frames_per_batch (a resumed run continues up to this)
frames_per_batch: 1000  # env steps per collector batch (between update phases); fixed for the whole run
# Random warm-up frames bypass the policy chain: the collector's RandomPolicy writes `action` only, so
# `sac_action` is missing/zero and the buffer would teach SAC the wrong action. Keep 0: the blended policy
# (SAC's own exploration plus Pure Pursuit) collects from the first frame.
init_random_frames: 0
# sync: collect a batch, then update on it (one core busy at a time). async: a MultiAsyncCollector worker process
# collects the next batch while this process updates (both cores busy); the worker takes the learner's weights at
# each batch boundary, so every batch is collected with the weights of one update phase earlier. Bit-repeatable
# with num_workers 1; resume is exact in both modes (tr_forest.training.collection)
mode: sync
num_workers: 1        # env worker processes, one env each (sync: >1 is a MultiSyncCollector; async: its workers)
device: cpu           # device the collector writes batches to
# local: the collectors above, on this machine | ray: TorchRL's RayCollector over collector.ray.num_collectors
# Ray workers, each building its own env and perception chain (pip install -e '.[distributed]'; README,
# "Scaling out with Ray"); the learner stays here and extends its local replay buffer from their batches
backend: local
ray:                  # tr_forest.training.distributed.make_ray_collector (used with backend: ray only)
  # null: start a private local cluster for this run (127.0.0.1 only, no dashboard), shut down at the end;
  # a mapping: ray.init keyword arguments, e.g. {address: "ray://head:10001"} to join an existing cluster
  ray_init_config: null
  num_collectors: 2   # Ray workers (actors), one env each
  remote_cpus: 1.0    # CPUs each worker reserves in Ray's scheduler (a reservation, not a core pinning)
  remote_memory_gib: 2.0  # GiB of memory each worker reserves in Ray's scheduler
  local_num_cpus: null  # logical CPUs of the local cluster; null: num_collectors * remote_cpus (rounded up)
  # true: each batch is frames_per_batch split evenly over all workers (it must divide), workers wait for the
  # learner: reproducible, and a resumed run continues exactly. false: each batch is one worker's
  # frames_per_batch, the other workers keep collecting during the update (not bit-reproducible)
  sync: false
