"""docs/KEYS.md lists exactly the keys the env, the perception chain and the policy chain write."""

from __future__ import annotations

import re
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from tr_forest.training import factories as F

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)


def documented_keys() -> set[str]:
    """The first column of every key table in docs/KEYS.md, as "a" or "a/b" ("a/*" for a placeholder name)."""
    keys, in_key_table = set(), False
    for line in (ROOT / "docs" / "KEYS.md").read_text().splitlines():
        if line.startswith("| key |"):
            in_key_table = True
        elif not line.startswith("|"):
            in_key_table = False
        if not (in_key_table and line.startswith("| `")):
            continue
        cell = line.split("|")[1]
        for token in re.findall(r"`([^`]+)`", cell):
            nested = re.fullmatch(r'\("(\w+)", (?:"(\w+)"|(\w+))\)', token)
            if nested:
                keys.add(f"{nested[1]}/{nested[2] or '*'}")
            else:
                keys.add(token)
    return keys


def written_keys(*overrides) -> set[str]:
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train_sac", overrides=["env.map=C", "env.map_seeds=3", "network.hidden=[8]",
                                                          *overrides])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward, memory=F.memory_block(cfg))  # a recurrent actor's state
    _, policy = F.make_policy_parts(cfg, env)
    td = env.rollout(3, policy)
    env.close()
    keys = set()
    for key in td.keys(include_nested=True, leaves_only=True):
        key = key if isinstance(key, tuple) else (key,)
        if key[0] == "next":
            key = key[1:]
        keys.add("/".join(key))
    return keys


def test_keys_md_matches_the_keys_the_chain_writes():
    written = (written_keys("perception.fork={}")  # residual actor, ForkChoice on
               | written_keys("network.controller_prior=false")  # the paper's actor, PurePursuit after it
               | written_keys("network.recurrent.hidden_size=4"))  # the recurrent actor: its LSTM's keys
    documented = documented_keys()
    placeholders = {k[:-2] for k in documented if k.endswith("/*")}
    undocumented = {k for k in written if k not in documented and k.split("/")[0] not in placeholders}
    assert not undocumented, f"keys written but missing from docs/KEYS.md: {sorted(undocumented)}"
    stale = {k for k in documented - written if not (k.endswith("/*") and any(w.startswith(k[:-1]) for w in written))}
    assert not stale, f"keys in docs/KEYS.md that nothing writes: {sorted(stale)}"
