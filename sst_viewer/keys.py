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


def help_text() -> str:
    """The overlay listing every key, plus the mouse and pyvista's own keys."""
    lines = [f"{label:>6}  {what}" for _, label, what, _ in BINDINGS]
    lines += ["click  vertex error and coordinates", "     q  quit"]
    return "\n".join(lines)


def handle_key(explorer, keysym: str) -> bool:
    """Run the action bound to ``keysym``; ``False`` when nothing is bound to it."""
    for sym, _, _, action in BINDINGS:
        if sym == keysym:
            action(explorer)
            return True
    return False
