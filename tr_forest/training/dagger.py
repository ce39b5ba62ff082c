"""DAgger (Ross et al. 2011) for the end-to-end pixel policy (``tr_forest.modules.pixel_policy``), the stand-in
for the paper's reference [25]; the recipe is ``recipes/train_pixel_policy.py`` with
``configs/train_pixel_policy.yaml``.

Iteration 0 is behaviour cloning: the privileged ``OraclePlanner`` drives training worlds (seeds < 10000) of
every map family, its command perturbed by a turn rate drawn anew every ``noise_hold_steps`` steps (std
``noise_omega_radps``) so that the data also show how to come back to the path (DART, Laskey et al. 2017); every
visited state is recorded (frame at the network's input size, ``goal_rel``, ``velocity``) with the oracle's clean
command as its label. Iterations 1..K: the current learner drives new training worlds, the oracle taking a step
with probability beta_k = ``beta`` * ``beta_decay`` ** (k - 1); every visited state is labelled with the
oracle's command at that state (the oracle reads only ``privileged/pose`` and ``privileged/map_seed``, so it can
be asked anywhere the learner goes: :func:`oracle_label`), added to the aggregate, and the learner is trained
further on everything gathered so far (warm start). After each iteration the learner alone drives the
validation worlds (seeds in [100000, 200000): never a training world, never an evaluation's): success, collisions,
and the loss of its own commands against the oracle's on the states it visited.

Every iteration is checkpointed in ``state_dir`` (its labelled steps ``data_<k>.pt``; ``state.pt`` with every
iteration's weights and metrics): a run started again with ``resume=true`` continues after the last finished
iteration and ends as an uninterrupted run would (each iteration's randomness derives from the seed and its
index). ``out_dir`` is rewritten after each iteration: ``model.pt`` (the selected iteration's weights,
``select``), ``metrics.json``, ``config.yaml``.

| name | what |
|---|---|
| :func:`validate_config` | the recipe's keys, before anything is built |
| :func:`iteration_worlds` | the training worlds of each iteration: consecutive seeds of ``splits.train`` |
| :func:`oracle_label` | the oracle's command at the state of a tensordict |
| :func:`drive_episode` | one episode driven by the oracle, the learner or their mixture, every step labelled |
| :class:`DaggerRun` | the run: envs and oracles per map, the iterations, checkpoints, resume, outputs |
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase

from tr_forest import validation as V
from tr_forest.envs.forest_env import STATUS_NAMES, TRAIN_SEED_POOL, is_success
from tr_forest.envs.maps import MAPS
from tr_forest.io import load_torch, save_json, save_torch, save_yaml
from tr_forest.modules.oracle import OraclePlanner
from tr_forest.modules.pixel_policy import IN_KEYS, PixelPolicy, PixelPolicyNet, save_model, train_regressor
from tr_forest.validation import ConfigError

VAL_WORLDS = (100_000, 200_000)  # validation worlds: held out from training, below every evaluation's (200000+)
DATA_KEYS = ("frames", "goal_rel", "velocity", "action")  # what training reads; action is the oracle's label
RUN_ONLY_KEYS = ("out_dir", "state_dir", "overwrite", "resume", "threads")  # keys that never change the result


# ------------------------------------------------------------------------------------------------- config
def validate_config(cfg) -> None:
    """The recipe's keys (``configs/train_pixel_policy.yaml``): a ConfigError names the key and what is allowed."""
    V.check_int("seed", cfg.seed, low=0)
    V.check_int("threads", cfg.threads, low=1)
    maps = list(cfg.maps)
    if not maps or len(set(maps)) != len(maps) or any(m not in MAPS for m in maps):
        raise ConfigError(f"maps must be a non-empty list of distinct names from {sorted(MAPS)}, got {maps}")
    first, count = _split(cfg, "train")
    if first + count > TRAIN_SEED_POOL:
        raise ConfigError(f"splits.train must be training worlds (seeds < {TRAIN_SEED_POOL}), got {[first, count]}")
    first, count = _split(cfg, "val")
    if first < VAL_WORLDS[0] or first + count > VAL_WORLDS[1]:
        raise ConfigError(f"splits.val must lie in [{VAL_WORLDS[0]}, {VAL_WORLDS[1]}) (held out from training, "
                          f"never an evaluation's worlds), got {[first, count]}")
    d = cfg.dagger
    V.check_int("dagger.iterations", d.iterations, low=0)
    V.check_int("dagger.oracle_worlds", d.oracle_worlds, low=1)
    V.check_int("dagger.learner_worlds", d.learner_worlds, low=1)
    V.check_float("dagger.beta", d.beta, 0.0, 1.0)
    V.check_float("dagger.beta_decay", d.beta_decay, 0.0, 1.0)
    V.check_int("dagger.record_every", d.record_every, low=1)
    V.check_float("dagger.noise_omega_radps", d.noise_omega_radps, 0.0)
    V.check_int("dagger.noise_hold_steps", d.noise_hold_steps, low=1)
    V.check_choice("dagger.select", d.select, ("best", "last"))
    t = cfg.train
    V.check_int("train.first_steps", t.first_steps, low=1)
    V.check_int("train.steps", t.steps, low=1)
    V.check_int("train.batch_size", t.batch_size, low=1)
    V.check_float("train.lr", t.lr, 0.0, low_open=True)
    V.check_float("train.weight_decay", t.weight_decay, 0.0)
    V.check_int("train.shift_px", t.shift_px, low=0)
    V.check_float("train.brightness", t.brightness, 0.0, 1.0, high_open=True)
    V.check_bool("train.hflip", t.hflip)
    if any(w < 0 for w in V.check_pair("train.loss_weights", list(t.loss_weights))):
        raise ConfigError(f"train.loss_weights must be two weights >= 0, got {list(t.loss_weights)}")
    iteration_worlds(cfg)  # the pool holds every iteration's worlds


def _split(cfg, name: str) -> tuple[int, int]:
    split = list(cfg.splits[name])
    if len(split) != 2:
        raise ConfigError(f"splits.{name} must be [first seed, count], got {split}")
    return V.check_int(f"splits.{name} first", split[0], low=0), V.check_int(f"splits.{name} count", split[1], low=1)


def iteration_worlds(cfg) -> list[list[int]]:
    """The training worlds (seeds, the same for every map family) of iterations 0..K: ``dagger.oracle_worlds``
    for the oracle's iteration, then ``dagger.learner_worlds`` each, consecutive seeds from ``splits.train``."""
    first, count = _split(cfg, "train")
    sizes = [cfg.dagger.oracle_worlds] + [cfg.dagger.learner_worlds] * cfg.dagger.iterations
    if sum(sizes) > count:
        raise ConfigError(f"splits.train holds {count} worlds but the iterations use {sum(sizes)} "
                          "(dagger.oracle_worlds + dagger.iterations * dagger.learner_worlds)")
    starts = first + np.cumsum([0, *sizes[:-1]])
    return [list(range(int(s), int(s) + n)) for s, n in zip(starts, sizes)]


def beta_of(cfg, iteration: int) -> float:
    """The probability that the oracle drives a step in ``iteration``: 1 in iteration 0, then beta * decay^(k-1)."""
    return 1.0 if iteration == 0 else float(cfg.dagger.beta) * float(cfg.dagger.beta_decay) ** (iteration - 1)


def recipe(cfg) -> dict:
    """The keys that decide the result (all but where it writes and how many threads), what ``resume`` compares;
    ``dagger.iterations`` is left out: a resumed run may add iterations (each one's worlds stay where they were)."""
    plain = OmegaConf.to_container(cfg, resolve=True)
    plain["dagger"].pop("iterations", None)
    return {k: v for k, v in plain.items() if k not in RUN_ONLY_KEYS}


# ------------------------------------------------------------------------------------------------- episodes
def oracle_label(oracle: OraclePlanner, td: TensorDictBase) -> torch.Tensor:
    """The oracle's command (v, omega) at the state of ``td``: it reads only ``privileged/map_seed`` and
    ``privileged/pose`` (the true pose), so any state the learner reaches can be labelled."""
    privileged = td.get("privileged").select("map_seed", "pose")
    return oracle(TensorDict({"privileged": privileged}, batch_size=td.batch_size)).get(oracle.out_keys[0])


def drive_episode(env, oracle: OraclePlanner, learner: PixelPolicy | None, resize: Callable, beta: float,
                  rng: np.random.Generator, noise_omega_radps: float = 0.0, noise_hold_steps: int = 5,
                  record_every: int = 1) -> tuple[dict, dict]:
    """One episode of ``env`` (a ``ForestTrailEnv`` with its world and seed set) from ``reset``. Each step the
    oracle drives with probability ``beta`` (always without a learner), its command plus the held turn-rate noise;
    else the learner drives. Every ``record_every``-th step is recorded with the oracle's clean command as label.
    Returns ``(steps, episode)``: ``steps`` holds ``DATA_KEYS`` (frames resized by ``resize``), ``learner_action``
    (with a learner) and ``oracle_drove``; ``episode`` is the summary (status, success, collisions, progress)."""
    low, high = torch.from_numpy(env.action_low), torch.from_numpy(env.action_high)
    rows: dict[str, list] = {k: [] for k in (*DATA_KEYS, "learner_action", "oracle_drove")}
    td, noise, oracle_steps, steps = env.reset(), 0.0, 0, 0
    while True:
        label = oracle_label(oracle, td)
        mine = None if learner is None else learner(td.select(*IN_KEYS))["action"]
        if steps % noise_hold_steps == 0:
            noise = float(rng.normal(0.0, noise_omega_radps)) if noise_omega_radps > 0 else 0.0
        oracle_drives = mine is None or rng.random() < beta
        if steps % record_every == 0:
            for key, value in (("frames", resize(td["pixels"][None])[0]), ("goal_rel", td["goal_rel"]),
                               ("velocity", td["velocity"]), ("action", label),
                               ("oracle_drove", torch.tensor(oracle_drives))):
                rows[key].append(value)
            if mine is not None:
                rows["learner_action"].append(mine)
        action = label + torch.tensor([0.0, noise]) if oracle_drives else mine
        td["action"] = torch.minimum(torch.maximum(action, low), high)
        td = env.step(td)["next"]
        oracle_steps, steps = oracle_steps + oracle_drives, steps + 1
        if bool(td["done"].item()):
            break
    out = {k: torch.stack(v) for k, v in rows.items() if v}
    return out, episode_summary(env, td, steps, oracle_steps / steps)


def episode_summary(env, td: TensorDictBase, steps: int, oracle_share: float) -> dict:
    priv, world = td["privileged"], env.world
    status, collisions = int(priv["status"].item()), int(priv["collision_count"].item())
    progress = (float(priv["route_progress"].item()) - world.start_s) / (world.goal_s - world.start_s)
    return {"map": env.map_spec.name, "world": int(priv["map_seed"].item()), "status": STATUS_NAMES[status],
            "success": bool(is_success(status, collisions)), "collisions": collisions, "steps": steps,
            "progress": round(min(max(progress, 0.0), 1.0), 3), "oracle_share": round(oracle_share, 3)}


def summarize_episodes(episodes: list[dict], maps: list[str]) -> dict:
    """Episodes, successes, success rate, collisions per episode, mean route progress: overall and per map."""
    def stats(eps):
        n = max(len(eps), 1)
        return {"episodes": len(eps), "successes": sum(e["success"] for e in eps),
                "success_rate": sum(e["success"] for e in eps) / n,
                "collisions_per_episode": sum(e["collisions"] for e in eps) / n,
                "progress": sum(e["progress"] for e in eps) / n}
    return {**stats(episodes), "per_map": {m: stats([e for e in episodes if e["map"] == m]) for m in maps}}


def concat(chunks: list[dict], keys: tuple[str, ...] = DATA_KEYS) -> dict:
    return {k: torch.cat([c[k] for c in chunks]) for k in keys}


def differing_keys(a, b, prefix: str = "") -> list[str]:
    """The dotted keys where the plain values ``a`` and ``b`` differ (a key missing on one side counts)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [k for key in sorted(set(a) | set(b), key=str)
                for k in differing_keys(a.get(key), b.get(key), f"{prefix}.{key}" if prefix else str(key))]
    return [] if a == b else [prefix]


def command_loss(net: PixelPolicyNet, commands: torch.Tensor, labels: torch.Tensor, weights) -> float:
    """The training loss of given ``commands`` against the ``labels``: weighted squared error, normalised units."""
    error = (net.normalize(commands) - net.normalize(labels)) ** 2
    return float((error * torch.as_tensor(weights, dtype=torch.float32)).sum(-1).mean())


# ------------------------------------------------------------------------------------------------- the run
class DaggerRun:
    """The DAgger run of the recipe config ``cfg`` (checked by :func:`validate_config`), writing to ``out_dir``
    and checkpointing to ``state_dir`` (absolute or relative to the working directory)."""

    def __init__(self, cfg, out_dir: str | Path, state_dir: str | Path, log: Callable = print) -> None:
        from tr_forest.training.factories import _plain, compose_config

        validate_config(cfg)
        self.cfg, self.out, self.state_dir, self.log = cfg, Path(out_dir), Path(state_dir), log
        self.maps, self.worlds = list(cfg.maps), iteration_worlds(cfg)
        sac = compose_config("train_sac", list(cfg.train_sac_overrides))
        self.env_kw, self.oracle_kw = _plain(sac.env), _plain(sac.policy.get("oracle", {}))
        bounds = {"v_limits_mps": list(self.env_kw["v_limits_mps"]),
                  "omega_limit_rps": float(self.env_kw["omega_limit_rps"])}
        torch.manual_seed(int(np.random.SeedSequence([cfg.seed, 3]).generate_state(1)[0]))  # the initial weights
        with V.config_block("model", _plain(cfg.model)):
            self.net = PixelPolicyNet(**bounds, **_plain(cfg.model))
        self.bounds = bounds
        self._envs: dict[str, tuple] = {}
        self.chunks: list[dict] = []
        self.models: list[dict] = []
        self.metrics: list[dict] = []

    def env(self, map_name: str) -> tuple:
        """``(env, oracle)`` of a map family, built once: the env block of train_sac.yaml (with
        ``train_sac_overrides``), the oracle with train_sac's ``policy.oracle`` block."""
        from tr_forest.envs import ForestTrailEnv

        if map_name not in self._envs:
            with V.config_block("env", self.env_kw):
                env = ForestTrailEnv(**{**self.env_kw, "map": map_name, "map_seeds": None, "seed_mode": "cycle"})
            with V.config_block("policy.oracle", self.oracle_kw):
                oracle = OraclePlanner(env.map_spec, **{"omega_limit_rps": float(env.action_high[1]),
                                                        **self.oracle_kw})
            self._envs[map_name] = (env, oracle)
        return self._envs[map_name]

    def drive(self, map_name: str, world: int, entropy: list[int], learner, beta: float, noise: float) -> tuple:
        """One episode on ``world`` of ``map_name``; its env seed and noise derive from ``entropy`` alone."""
        env, oracle = self.env(map_name)
        seed = int(np.random.SeedSequence(entropy).generate_state(1)[0])
        env.set_map_seeds([world], "cycle")
        env.set_seed(seed)
        torch.manual_seed(seed)
        d = self.cfg.dagger
        with torch.no_grad():
            return drive_episode(env, oracle, learner, self.net.resize, beta, np.random.default_rng(seed),
                                 noise_omega_radps=noise, noise_hold_steps=d.noise_hold_steps,
                                 record_every=d.record_every)

    def learner(self) -> PixelPolicy:
        return PixelPolicy(self.net, **self.bounds)

    def collect(self, iteration: int) -> tuple[dict, list[dict]]:
        """The labelled steps of ``iteration``'s training worlds, every map family, and their episodes."""
        beta, learner = beta_of(self.cfg, iteration), None if iteration == 0 else self.learner()
        chunks, episodes = [], []
        for k, map_name in enumerate(self.maps):
            for world in self.worlds[iteration]:
                steps, episode = self.drive(map_name, world, [self.cfg.seed, 0, iteration, k, world], learner,
                                            beta, float(self.cfg.dagger.noise_omega_radps))
                chunks.append(steps)
                episodes.append({**episode, "iteration": iteration})
                self.log(f"iteration {iteration} {map_name}/{world}: {episode['status']}, {episode['steps']} "
                         f"steps, progress {episode['progress']:.2f}, collisions {episode['collisions']}")
        return concat(chunks, (*DATA_KEYS, "oracle_drove")), episodes

    def validate(self) -> dict:
        """The learner alone on the validation worlds of every map family: episodes, their summary, and the
        loss of its commands against the oracle's labels on the states it visited (``loss``)."""
        first, count = _split(self.cfg, "val")
        learner, episodes, commands, labels = self.learner(), [], [], []
        for k, map_name in enumerate(self.maps):
            for world in range(first, first + count):
                steps, episode = self.drive(map_name, world, [self.cfg.seed, 1, k, world], learner, 0.0, 0.0)
                episodes.append(episode)
                commands.append(steps["learner_action"])
                labels.append(steps["action"])
        loss = command_loss(self.net, torch.cat(commands), torch.cat(labels), list(self.cfg.train.loss_weights))
        return {**summarize_episodes(episodes, self.maps), "loss": loss, "per_episode": episodes}

    def train(self, iteration: int) -> list[dict]:
        t = self.cfg.train
        steps = t.first_steps if iteration == 0 else t.steps
        seed = int(np.random.SeedSequence([self.cfg.seed, 2, iteration]).generate_state(1)[0])
        torch.manual_seed(seed)
        return train_regressor(self.net, concat(self.chunks), steps, batch_size=t.batch_size, lr=t.lr,
                               weight_decay=t.weight_decay, shift_px=t.shift_px, brightness=t.brightness,
                               hflip=t.hflip, loss_weights=list(t.loss_weights), seed=seed, log=self.log)

    def iteration(self, k: int) -> dict:
        """Collect, aggregate, train, validate: iteration ``k``'s metrics (the weights go to ``self.models``)."""
        start = time.time()
        chunk, episodes = self.collect(k)
        self.chunks.append(chunk)
        collect_s, start = time.time() - start, time.time()
        history = self.train(k)
        train_s, start = time.time() - start, time.time()
        val = self.validate()
        self.models.append({n: v.clone() for n, v in self.net.state_dict().items()})
        record = {"iteration": k, "beta": beta_of(self.cfg, k), "worlds": self.worlds[k],
                  "new_steps": len(chunk["action"]), "dataset_size": sum(len(c["action"]) for c in self.chunks),
                  "collect": {**summarize_episodes(episodes, self.maps),
                              "oracle_share": float(chunk["oracle_drove"].float().mean()), "per_episode": episodes},
                  "train": {"steps": history[-1]["step"], "loss": history[-1]["loss"], "history": history},
                  "val": val, "collect_s": round(collect_s, 1), "train_s": round(train_s, 1),
                  "val_s": round(time.time() - start, 1)}
        self.log(f"iteration {k}: dataset {record['dataset_size']} steps, train loss {record['train']['loss']:.4f}, "
                 f"val success {val['success_rate']:.2f} ({val['successes']}/{val['episodes']}), "
                 f"val loss {val['loss']:.4f}")
        return record

    # -------------------------------------------------------------------------------------------- checkpoints
    def save_state(self, k: int) -> None:
        save_torch(self.chunks[k], self.state_dir / f"data_{k}.pt")
        save_torch({"recipe": recipe(self.cfg), "iterations": k + 1, "models": self.models,
                    "metrics": self.metrics}, self.state_dir / "state.pt")

    def load_state(self) -> int:
        """The finished iterations of ``state_dir`` (their data, weights and metrics); the next iteration's index.
        A state made with another recipe is a ConfigError naming the keys that differ."""
        state = load_torch(self.state_dir / "state.pt", what="DAgger state")
        differ = differing_keys(state["recipe"], recipe(self.cfg))
        if differ:
            raise ConfigError(f"state_dir {self.state_dir} was made with other {differ}: resume "
                              "with the same configuration, or start a new run")
        done = int(state["iterations"])
        if done > self.cfg.dagger.iterations + 1:
            raise ConfigError(f"state_dir {self.state_dir} holds {done} iterations, more than dagger.iterations="
                              f"{self.cfg.dagger.iterations} asks for")
        self.chunks = [load_torch(self.state_dir / f"data_{k}.pt", what="DAgger data") for k in range(done)]
        self.models, self.metrics = list(state["models"]), list(state["metrics"])
        self.net.load_state_dict(self.models[-1])
        return done

    def selected(self) -> int:
        """The iteration whose weights ``model.pt`` holds: the last, or the best on validation: the highest success
        rate, then the fewest collisions per episode, the most route progress, the later iteration (more data).
        The validation loss is no criterion: each learner is scored on the states it visits itself, so a learner
        that reaches harder states scores worse."""
        if self.cfg.dagger.select == "last":
            return len(self.metrics) - 1
        def score(k: int) -> tuple:
            val = self.metrics[k]["val"]
            return val["success_rate"], -val["collisions_per_episode"], round(val["progress"], 3), k

        return max(range(len(self.metrics)), key=score)

    def write_outputs(self, total_s: float) -> None:
        k = self.selected()
        model = PixelPolicyNet(**self.net.config)
        model.load_state_dict(self.models[k])
        val = self.metrics[k]["val"]
        save_model(model, self.out / "model.pt", iteration=k, val_success_rate=val["success_rate"],
                   val_loss=val["loss"])
        save_json({"selected_iteration": k, "select": self.cfg.dagger.select,
                   "val_success_rate": val["success_rate"], "val_loss": val["loss"],
                   "parameters": sum(p.numel() for p in model.parameters()), "env": self.env_kw,
                   "oracle": self.oracle_kw, "total_s": round(total_s, 1), "iterations": self.metrics},
                  self.out / "metrics.json")
        save_yaml(self.cfg, self.out / "config.yaml")

    def run(self) -> dict:
        """Every iteration not yet in ``state_dir`` (all of them unless ``resume``), checkpointed and written out
        after each; the metrics of the last."""
        start, done = time.time(), self.load_state() if self.cfg.resume else 0
        spent = sum(m["collect_s"] + m["train_s"] + m["val_s"] for m in self.metrics)
        for k in range(done, self.cfg.dagger.iterations + 1):
            self.metrics.append(self.iteration(k))
            self.save_state(k)
            self.write_outputs(spent + time.time() - start)
        if done > self.cfg.dagger.iterations:  # nothing left to run: the outputs again
            self.write_outputs(spent)
        return self.metrics[-1]

    def close(self) -> None:
        for env, _ in self._envs.values():
            env.close()
        self._envs.clear()
