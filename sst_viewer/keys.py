"""The key bindings and their help overlay.

Keys only change the playback state (through :mod:`sst_viewer.state`) or ask the explorer
for a view action.  None of them is one pyvista or VTK binds already (q, b, v, C, Up,
Down, plus, minus, e, w, s, r, f, p, 3, j, t), nor VTK's c/a (camera/actor mode), m, u, or
i (which switches VTK widgets such as the frame slider on and off).
"""

from __future__ import annotations

from sst_viewer import state

# (key symbol as VTK names it, label in the help, action on an Explorer-like object)
BINDINGS = (
    ("space", "space", "play / pause", lambda ex: ex.apply(state.toggle_play)),
    ("Right", "Right", "next frame", lambda ex: ex.apply(lambda s: state.step(s, 1))),
    ("Left", "Left", "previous frame", lambda ex: ex.apply(lambda s: state.step(s, -1))),
    ("Home", "Home", "first frame", lambda ex: ex.apply(state.first)),
    ("End", "End", "last frame", lambda ex: ex.apply(state.last)),
    ("bracketright", "]", "faster (fps up)", lambda ex: ex.apply(state.faster)),
    ("bracketleft", "[", "slower (fps down)", lambda ex: ex.apply(state.slower)),
    ("l", "l", "loop on / off", lambda ex: ex.apply(state.toggle_loop)),
    ("g", "g", "grab a screenshot (PNG)", lambda ex: ex.save_screenshot()),
    ("o", "o", "reset the camera", lambda ex: ex.reset_camera()),
    ("h", "h", "show / hide this help", lambda ex: ex.toggle_help()),
)


# ``--explore``: the same keys plus these, whose actions take the explore controls
# (:class:`sst_viewer.explore_window.ExploreControls`)
EXPLORE_BINDINGS = (
    ("n", "n", "next phenotype parameter", lambda c: c.select_next()),
    ("period", ".", "parameter up 0.1 (a slider)", lambda c: c.step_value(1)),
    ("comma", ",", "parameter down 0.1", lambda c: c.step_value(-1)),
    ("x", "x", "next garment", lambda c: c.next_choice("garment")),
    ("k", "k", "next source body", lambda c: c.next_choice("source")),
    ("d", "d", "next motion", lambda c: c.next_choice("motion")),
)


def help_text(columns: int = 1, extra: tuple = ()) -> str:
    """The overlay listing every key, plus the mouse and pyvista's own keys.

    ``columns`` side by side, filled top to bottom, so the list fits a short strip;
    ``extra`` bindings (e.g. :data:`EXPLORE_BINDINGS`) are listed after the others.
    """
    lines = [f"{label:>6}  {what}" for _, label, what, _ in (*BINDINGS, *extra)]
    lines += ["click  vertex error / timeline: jump", "     q  quit"]
    rows = -(-len(lines) // columns)
    width = max(len(line) for line in lines) + 3
    cols = [lines[i * rows : (i + 1) * rows] for i in range(columns)]
    return "\n".join(
        "".join(c[r].ljust(width) for c in cols if r < len(c)).rstrip() for r in range(rows)
    )


def handle_key(explorer, keysym: str, bindings: tuple = BINDINGS) -> bool:
    """Run the action of ``bindings`` bound to ``keysym``; ``False`` when there is none."""
    for sym, _, _, action in bindings:
        if sym == keysym:
            action(explorer)
            return True
    return False
