"""The README's animation: the PUMA 560 sliding along the table while pressing down (law "jt"),
drawn by :mod:`jaximp.animation` from the model's geoms, with the contact force as an arrow.

  python experiments/animations.py

Writes experiments/results/wall_move.gif (twice real time, 10 frames per second) and one frame of
it as wall_move_frame.png.
"""

from pathlib import Path

import jaximp
from jaximp import animation, scenario

OUT = Path(__file__).parent / "results"


def main():
    sc = scenario.wall()
    result = jaximp.simulate(sc.arm, sc.reference, sc.gains, scene=sc.wall, q0=sc.q0)
    anim = animation.animate(result, sc.arm, fps=10, speed=2.0, dpi=60, scene=sc.wall, titles=["PUMA 560 along a table, F_d = 10 N"])
    animation.save_frame(anim, 20, OUT / "wall_move_frame.png")  # mid-slide
    path = animation.save(anim, OUT / "wall_move.gif")
    print(f"wrote {path} and {OUT / 'wall_move_frame.png'}")


if __name__ == "__main__":
    main()
