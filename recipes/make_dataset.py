"""Render a labelled trail-segmentation dataset from maps A, B and C.

    python recipes/make_dataset.py                       # configs/make_dataset.yaml
    python recipes/make_dataset.py splits.train=[0,10] out_dir=data/small

A privileged route follower drives each world with a correlated steering perturbation, so frames show the trail
from on-centre and off-centre poses under each world's random lighting; every ``frame_every``-th frame is kept
with its exact mask (``trail_mask_gt``). Output format: ``tr_forest.segmenters.dataset``.
"""

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from tr_forest.envs import ForestTrailEnv
from tr_forest.segmenters.dataset import DatasetWriter
from tr_forest.trail.camera import CameraModel
from tr_forest.validation import exit_on_config_error


def drive_world(env: ForestTrailEnv, rng: np.random.Generator, cfg: DictConfig):
    """Yield (image, mask, step) along one perturbed trail-following drive of the current world."""
    speed = rng.uniform(*cfg.drive.speed_mps)
    lookahead = rng.uniform(*cfg.drive.lookahead_m)
    decay = np.exp(-env.control_dt_s / cfg.drive.noise_tau_s)
    noise = 0.0
    td = env.reset()
    for step in range(cfg.steps_per_world):
        if step % cfg.frame_every == 0:
            yield td["pixels"], td["trail_mask_gt"], step
        noise = decay * noise + np.sqrt(1 - decay**2) * rng.normal(0, cfg.drive.omega_noise_rps)
        action = env.route_follow_action(lookahead_m=lookahead, speed_mps=speed)
        action[1] = float(np.clip(action[1] + noise, env.action_low[1], env.action_high[1]))
        td["action"] = action
        td = env.step(td)["next"]
        if td["done"].item():
            break


@hydra.main(config_path="../configs", config_name="make_dataset", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(cfg.seed)
    camera = CameraModel(width_px=cfg.camera.width_px, height_px=cfg.camera.height_px)
    jobs = [(m, split, s) for m in cfg.maps for split, (first, count) in cfg.splits.items()
            for s in range(first, first + count)]
    attrs = {"config": OmegaConf.to_container(cfg, resolve=True), "generator": "recipes/make_dataset.py"}
    envs = {m: ForestTrailEnv(map=m, camera=camera, shadow_probability=cfg.shadow_probability) for m in cfg.maps}
    for env in envs.values():
        env.set_seed(cfg.seed)
    with DatasetWriter(cfg.out_dir, overwrite=cfg.overwrite, attrs=attrs) as writer:
        for map_name, split, seed in tqdm(jobs, desc="worlds"):
            env = envs[map_name]
            env.set_map_seeds([seed], "cycle")
            for image, mask, step in drive_world(env, rng, cfg):
                writer.add(image, mask, map_name, seed, split, info={"step": step})
    for env in envs.values():
        env.close()
    print(f"wrote {cfg.out_dir}")


if __name__ == "__main__":
    main()
