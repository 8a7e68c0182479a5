"""The recipe section ``env:`` of the four-room tasks (:class:`FourRoomsConfig`, pydantic, unknown keys
rejected), the tasks' canonical names and a task's one line. Imports pydantic only: recipes validate
(``ebtl study status``, ``report compare --study``) without numpy, minigrid or torch."""
from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

#: Start rooms used when ``FourRoomsConfig.start_rooms`` is None.
DEFAULT_START_ROOMS: dict[str, tuple[int, ...]] = {"alt_goal": (1, 2, 3, 4), "locked_room": (1, 2)}

#: canonical names of the four (task, variant) pairs (env list, run labels, gymnasium ids)
TASK_NAMES: dict[tuple[str, str], str] = {
    (task, variant): f"minigrid-{task}-{variant}" for task in ("alt_goal", "locked_room") for variant in ("source", "target")
}
#: gymnasium ids of the four (task, variant) pairs.
ENV_IDS: dict[tuple[str, str], str] = {key: f"EBTL/{name}-v0" for key, name in TASK_NAMES.items()}


class FourRoomsConfig(BaseModel):
    """Recipe section ``env:`` for the MiniGrid four-room tasks."""

    model_config = ConfigDict(extra="forbid")

    family: Literal["minigrid"] = Field(
        "minigrid", description="Environment family discriminator; always 'minigrid' here."
    )
    task: Literal["alt_goal", "locked_room"] = Field(
        ...,
        description="'alt_goal': Alternating Goal Room; 'locked_room': unlocked-to-locked Locked Room.",
    )
    variant: Literal["source", "target"] = Field(
        "source", description="'source' is the teacher's task, 'target' the student's."
    )
    num_envs: int = Field(8, ge=1, description="Number of env copies stepped together (batched env).")
    room_size: int = Field(
        3,
        ge=2,
        le=8,
        description="Interior cells per side of each square room; grid side is 2*room_size+3.",
    )
    max_steps: int = Field(
        100, ge=1, description="Episode step limit; reaching it ends the episode as truncated."
    )
    observation: Literal["full", "agent_view"] = Field(
        "full",
        description=(
            "'full': the whole grid encoded as minigrid's FullyObsWrapper does, uint8 (W, H, 3); "
            "'agent_view': minigrid's egocentric 7x7x3 view."
        ),
    )
    start_rooms: list[Literal[1, 2, 3, 4]] | None = Field(
        None,
        description=(
            "Rooms the agent may start in (room chosen uniformly, then a cell). None = task default: "
            "alt_goal any of 1-4, locked_room the upper rooms 1 and 2."
        ),
    )
    # keys added after runs existed: at their default they stay out of the recipe hash (recipe.ADDED_LATER)
    reward: Literal["constant", "minigrid"] = Field(
        "constant",
        description=(
            "Reward on reaching the goal: 'constant' exactly 1.0; 'minigrid' MiniGrid's own "
            "1 - 0.9 * step_count / max_steps (0 elsewhere either way)."
        ),
        json_schema_extra={"added_later": True},
    )
    engine: Literal["native", "minigrid"] = Field(
        "native",
        description=(
            "Batched implementation used for training: 'native' array operations over all copies "
            "(FourRoomsNative), 'minigrid' a loop over minigrid env copies (FourRoomsBatched, the "
            "reference). Both return identical data for the same seed."
        ),
        json_schema_extra={"added_later": True},
    )

    @field_validator("start_rooms")
    @classmethod
    def _check_start_rooms(cls, v: list[int] | None) -> list[int] | None:
        if v is None:
            return v
        if not v:
            raise ValueError("start_rooms must name at least one room (or be null for the default)")
        if len(set(v)) != len(v):
            raise ValueError(f"start_rooms has duplicates: {v}")
        return v

    def resolved_start_rooms(self) -> tuple[int, ...]:
        """``start_rooms``, or the task default when it is None."""
        return tuple(self.start_rooms) if self.start_rooms is not None else DEFAULT_START_ROOMS[self.task]

    @property
    def env_id(self) -> str:
        """The gymnasium id of this (task, variant)."""
        return ENV_IDS[(self.task, self.variant)]


def label(config: FourRoomsConfig) -> str:
    """Canonical name: ``minigrid-<task>-<variant>``, plus what differs from the paper's geometry."""
    name = TASK_NAMES[(config.task, config.variant)]
    if config.room_size != 3:
        name += f"-r{config.room_size}"
    if config.observation != "full":
        name += f"-{config.observation}"
    return name


_TASK_TEXT = {
    ("alt_goal", "source"): "Alternating Goal, the teacher's task: the goal is in room 1 (upper left)",
    ("alt_goal", "target"): "Alternating Goal, the student's task: the goal is in room 1 or room 3 (lower right), 1/2 each",
    ("locked_room", "source"): "Locked Room, the teacher's task: from an upper room to the goal in a lower one, doorways open",
    ("locked_room", "target"): "Locked Room, the student's task: the only way down is a locked door; fetch the key first",
}


def describe(fields: dict) -> str:
    """One line of what a named task is (`ebtl env list`)."""
    return _TASK_TEXT[(fields["task"], fields["variant"])]
