"""The four-room grid's fixed facts, pure functions of ``room_size``: minigrid's actions, the action-mask
rows by what the agent faces (appendix A.1.1), the rooms, their cells and the doorways, and the missions.

Geometry (``room_size`` r, default 3; grid side 2r+3, 9x9 by default)::

    x ->  0 1 2 3 4 5 6 7 8
    y=0   # # # # # # # # #      rooms: 1 upper-left, 2 upper-right,
      1   # 1 1 1 # 2 2 2 #             3 lower-right, 4 lower-left
      2   # 1 1 1 . 2 2 2 #      doorways ('.'), fixed, at the centre of
      3   # 1 1 1 # 2 2 2 #      each wall segment: 1-2 (4,2), 2-3 (6,4),
      4   # # . # # # . # #                         3-4 (4,6), 4-1 (2,4)
      5   # 4 4 4 # 3 3 3 #
      6   # 4 4 4 . 3 3 3 #
      7   # 4 4 4 # 3 3 3 #
      8   # # # # # # # # #

For an even ``room_size`` the centre of a wall segment is between two cells; the doorway takes the
upper/left one (offset ``(r - 1) // 2`` from the segment's first cell).

Coordinates are minigrid's ``(x, y)`` = (column, row); ``grid.encode()`` and therefore the full-grid
observation are indexed ``[x, y, channel]`` (shape ``(W, H, 3)``, as minigrid's FullyObsWrapper).
"""
from __future__ import annotations

import numpy as np
from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX

#: minigrid's action set, in index order.
ACTION_NAMES: tuple[str, ...] = ("left", "right", "forward", "pickup", "drop", "toggle", "done")
NUM_ACTIONS = len(ACTION_NAMES)

#: Colour of the locked door and of its key (fixed, as in minigrid's DoorKey).
DOOR_COLOR = "yellow"


AGENT_CODE = (OBJECT_TO_IDX["agent"], COLOR_TO_IDX["red"])
# (dx, dy) per minigrid direction 0 right, 1 down, 2 left, 3 up (minigrid's DIR_TO_VEC, as ints).
DIRS = ((1, 0), (0, 1), (-1, 0), (0, -1))

# Action-mask rows indexed by what the agent faces (appendix A.1.1, rules 1-5):
# forward masked iff facing a Wall; pickup only facing a Key; toggle only facing a Door;
# drop and done always masked; left/right always valid.
FACING_OTHER, FACING_WALL, FACING_KEY, FACING_DOOR = 0, 1, 2, 3
MASKS = np.array(
    [
        # left  right  fwd    pickup drop   toggle done
        [True, True, True, False, False, False, False],  # empty / goal / anything else
        [True, True, False, False, False, False, False],  # wall
        [True, True, True, True, False, False, False],  # key
        [True, True, True, False, False, True, False],  # door (any state)
    ],
    dtype=bool,
)
FACING_KIND = {"wall": FACING_WALL, "key": FACING_KEY, "door": FACING_DOOR}

def grid_side(room_size: int) -> int:
    """Side of the square grid: 1-cell outer wall, two rooms and one wall per axis."""
    return 2 * room_size + 3


def room_bounds(room: int, room_size: int) -> tuple[int, int, int, int]:
    """Inclusive interior bounds ``(x0, y0, x1, y1)`` of room 1 (upper-left), 2 (upper-right),
    3 (lower-right) or 4 (lower-left)."""
    if room not in (1, 2, 3, 4):
        raise ValueError(f"room must be 1, 2, 3 or 4, got {room!r}")
    x0 = 1 if room in (1, 4) else room_size + 2
    y0 = 1 if room in (1, 2) else room_size + 2
    return x0, y0, x0 + room_size - 1, y0 + room_size - 1


def room_cells(room: int, room_size: int) -> list[tuple[int, int]]:
    """The interior cells of a room, row by row (y, then x)."""
    x0, y0, x1, y1 = room_bounds(room, room_size)
    return [(x, y) for y in range(y0, y1 + 1) for x in range(x0, x1 + 1)]


def doorways(room_size: int) -> dict[str, tuple[int, int]]:
    """The four fixed doorway cells, keyed by the rooms they join: ``"1-2"``, ``"2-3"``, ``"3-4"``,
    ``"4-1"``. Each sits at the centre of its wall segment (upper/left cell of the two central ones
    when ``room_size`` is even)."""
    c = room_size + 1  # the central wall row / column
    d = (room_size - 1) // 2
    return {
        "1-2": (c, 1 + d),
        "2-3": (c + 1 + d, c),
        "3-4": (c, c + 1 + d),
        "4-1": (1 + d, c),
    }


def room_of(x: int, y: int, room_size: int) -> int | None:
    """Room number of an interior cell, None for walls and doorways."""
    c = room_size + 1
    side = grid_side(room_size)
    if not (0 < x < side - 1 and 0 < y < side - 1) or x == c or y == c:
        return None
    if y < c:
        return 1 if x < c else 2
    return 4 if x < c else 3


def mission_alt_goal() -> str:
    return "get to the green goal square"


def mission_locked_room() -> str:
    return "find the key, unlock the door and get to the green goal square"
