"""A safety shield after the blend: the command that is executed passes Pure Pursuit's own safety checks.

Pure Pursuit checks its command against the LiDAR (the arc check, ``tr_forest.modules.arc_check``) and backs off
when the wheels slip (``stuck_recovery``). The blend ``lam * a_SAC + (1 - lam) * a_PP`` then moves the command by
SAC's share, after those checks: an arc Pure Pursuit had steered off a trunk can be steered back into it, and a
back-off can be cancelled by a forward residual. The full system trained for 70k decisions (code 456fab4) drove
into trunks on Map A that Pure Pursuit alone passes (held-out worlds 400002 and 400004: stuck after 5 and 2
contacts). ``ActionShield`` runs the same checks on the blended ``action``, as a collision monitor after a local
planner does in Nav2: whatever proposes the command, what drives has passed the checks. SAC still chooses among
the commands that pass them.

| parameter | default | unit | effect |
|---|---|---|---|
| ``controller`` | (required) | - | the ``PurePursuit`` whose checks are applied (its ``arc_*`` parameters, its LiDAR ray angles, ``recovery_speed_mps``); it is only read, never run |
| ``arc_check`` | None | - | sweep the robot's footprint along the blended command's arc against the LiDAR returns, as ``PurePursuit.use_arc_check`` does on its own command; None: whenever the controller's own ``use_arc_check`` is on (the shield runs the checks Pure Pursuit runs); True needs the controller built with ``lidar_angles_rad`` |
| ``keep_recovery`` | True | - | while ``stuck_recovery`` is True, execute the back-off (``recovery_speed_mps``, 0) whatever the blend says |

Keys read: ``action`` [..., 2], ``lidar`` [..., N] (arc check), ``stuck_recovery`` [..., 1] (when present). Keys
written: ``action`` (checked) and ``shield_active`` [..., 1] bool (the command was changed).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest import validation as V
from tr_forest.modules.pure_pursuit import PurePursuit


class ActionShield(TensorDictModuleBase):
    """Pure Pursuit's arc check and stuck back-off applied to the executed ``action`` (module docstring)."""

    def __init__(self, controller: PurePursuit, arc_check: bool | None = None, keep_recovery: bool = True) -> None:
        super().__init__()
        if not isinstance(controller, PurePursuit):
            raise V.ConfigError(f"blend.shield needs controller.name='pure_pursuit' (its arc check and back-off), "
                                f"got {type(controller).__name__}")
        if arc_check is None:
            arc_check = controller.params.use_arc_check
        self.arc_check = V.check_bool("arc_check", arc_check)
        self.keep_recovery = V.check_bool("keep_recovery", keep_recovery)
        if self.arc_check and controller.lidar_angles_rad is None:
            raise V.ConfigError("blend.shield with arc_check needs the controller's LiDAR: set "
                                "controller.pure_pursuit.use_arc_check=true")
        self.controller = controller
        self.in_keys = ["action", "lidar"] if self.arc_check else ["action"]
        self.out_keys = ["action", "shield_active"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        lidar = tensordict.get("lidar", None)
        if self.arc_check and lidar is None:
            raise KeyError("ActionShield with arc_check reads 'lidar', which the tensordict lacks")
        recovery = tensordict.get("stuck_recovery", None) if self.keep_recovery else None
        v, omega = self.controller.safety_checked(action[..., 0:1], action[..., 1:2], lidar, recovery,
                                                  arc_check=self.arc_check)
        checked = torch.cat([v, omega], dim=-1).to(action.dtype)
        tensordict.set("shield_active", (checked != action).any(dim=-1, keepdim=True))
        tensordict.set("action", checked)
        return tensordict
