# recipes/train_image_steering.py: the image-classification steering baseline (Giusti et al. 2016) of Tables 3-4.
# Frames rendered by the simulator on training worlds (map seeds < 10000), labelled left / straight / right from
# the true route; a small CNN trained from scratch on the CPU.
seed: 0                 # pose sampling, lighting, weight init and batch order
threads: 1              # torch intra-op threads (2 shared cores)
out_dir: runs/image_steering/${now:%Y-%m-%d_%H-%M-%S}  # model.pt, metrics.json, config.yaml (artifacts/image_steering holds the committed run)
overwrite: false        # true: delete a non-empty out_dir's files first; false: refuse it
data_cache: null        # a .pt path: frames and labels are loaded from it when it exists, else rendered and saved there
maps: [A, B, C]         # map families rendered
splits:                 # map seeds per split, per map: [first, count]; both inside the training pool (< 10000)
  train: [0, 60]        # training worlds
  val: [5000, 10]       # validation worlds: other training seeds, never the held-out evaluation worlds (>= 100000)
poses_per_world: 40     # frames rendered per world
pose:                   # tr_forest.modules.image_steering.render_world_frames: where the camera is placed
  lateral_fraction: 0.7 # lateral offset uniform within this fraction of the trail's half width
  yaw_offset_deg: 40.0  # heading offset uniform within +- this of the route's (Giusti's side cameras looked 30 deg off)
label:
  lookahead_m: 1.5      # bearing of the route point this far ahead (along the route) sets the label
  straight_deg: 15.0    # |bearing| <= this: straight; beyond: left (positive) or right (negative)
shadow_probability: 0.3 # chance a world renders with shadows (make_dataset's value: robustness to them)
camera:                 # tr_forest.trail.camera.CameraModel fields: must be the env's camera (default 160x120)
  width_px: 160
  height_px: 120
model:                  # tr_forest.modules.ImageSteeringNet
  input_hw: [60, 80]    # px, frames area-resized to this before the first convolution
  channels: [8, 16, 32, 32]   # output channels of the four conv blocks (4x fewer multiply-adds than 16-32-64-64: ~1 min an epoch on a busy core)
  pool_hw: [3, 4]       # adaptive average pool before the classifier (keeps where the trail is)
  hidden: 128           # hidden fully connected layer
  dropout: 0.3          # before the last layer, training only
train:                  # tr_forest.modules.image_steering.train_classifier
  epochs: 10
  batch_size: 64
  lr: 2.0e-3            # Adam, cosine-annealed to 0 over the epochs
  weight_decay: 1.0e-4
  hflip: true           # mirror half of every batch and swap left / right labels

hydra:
  help:
    header: |-
      recipes/train_image_steering.py: render labelled frames on training worlds and train the left / straight /
      right classifier of the image-steering baseline. Every key is commented in configs/train_image_steering.yaml.
    footer: |-
      Example: python recipes/train_image_steering.py splits.train=[0,10] train.epochs=2 out_dir=runs/image_steering/small
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/train_image_steering/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/train_image_steering/multirun/${now:%Y-%m-%d_%H-%M-%S}
