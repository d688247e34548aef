"""The compiled kernels in the interface: prepared when the extension is enabled, their progress
in the panel, and operators that wait for them without freezing Blender.

``production/warmup.py`` compiles the kernels on a thread of its own. In an interactive Blender,
:func:`start_warmup` starts it when the extension is enabled and a timer redraws the sidebar
while it runs. An operator that solves (a bake, a live start) runs :meth:`WaitsForKernels.
run_when_ready`: at once when the kernels are ready (always headless, where the solve compiles
what it needs at its first call and the command line says so first), else it goes modal, shows
the progress in the status bar and the cursor, and runs when they are.
"""

import logging
from collections.abc import Callable

import bpy

from ..production.warmup import WARMUP, WarmupStatus

__all__ = ["WaitsForKernels", "kernel_status_line", "start_warmup", "stop_warmup"]

logger = logging.getLogger(__name__)

_REDRAW_SECONDS = 0.5


def kernel_status_line(status: WarmupStatus | None = None) -> str:
    """One line for the panel: where the compiled kernels stand."""
    s = WARMUP.status if status is None else status
    if s.state == "compiling":
        return f"Kernels: {s.message}, {100 * s.fraction:.0f}% ({s.seconds:.0f} s)"
    return f"Kernels: {s.message}"


def _redraw_while_compiling() -> float | None:
    for window in getattr(bpy.context.window_manager, "windows", ()):
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.tag_redraw()
    return _REDRAW_SECONDS if WARMUP.status.state in ("idle", "compiling") else None


def start_warmup() -> None:
    """Start compiling the kernels in the background (interactive Blender only: headless,
    the work that needs them compiles them as it goes)."""
    if bpy.app.background:
        return
    WARMUP.start()
    if not bpy.app.timers.is_registered(_redraw_while_compiling):
        bpy.app.timers.register(_redraw_while_compiling, first_interval=_REDRAW_SECONDS)


def stop_warmup() -> None:
    """Stop redrawing for it (the compiling thread is a daemon and ends on its own)."""
    if bpy.app.timers.is_registered(_redraw_while_compiling):
        bpy.app.timers.unregister(_redraw_while_compiling)


class WaitsForKernels:
    """A mixin for operators whose work solves: :meth:`run_when_ready` runs ``work`` now, or
    once the kernels are ready while Blender stays responsive (Esc gives up)."""

    # plain attributes, not annotations: bpy reads an operator's annotations as properties
    _wait_timer = None
    _pending = None
    _modal_running = False

    def run_when_ready(self, context: bpy.types.Context,
                       work: Callable[[bpy.types.Context], set[str]]) -> set[str]:
        if bpy.app.background or context.window is None or WARMUP.status.ready:
            return work(context)
        WARMUP.start()
        self._pending = work
        wm = context.window_manager
        self._wait_timer = wm.event_timer_add(0.2, window=context.window)
        wm.modal_handler_add(self)
        self._modal_running = True
        wm.progress_begin(0, 100)
        self._show(context)
        return {"RUNNING_MODAL"}

    def _show(self, context: bpy.types.Context) -> None:
        status = WARMUP.status
        context.window_manager.progress_update(int(100 * status.fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(f"{kernel_status_line(status)}; "
                                              f"{getattr(self, 'bl_label', '')} starts when "
                                              "they are ready (Esc cancels)")

    def _stop_waiting(self, context: bpy.types.Context) -> None:
        wm = context.window_manager
        if self._wait_timer is not None:
            wm.event_timer_remove(self._wait_timer)
            self._wait_timer = None
        wm.progress_end()
        if context.workspace is not None:
            context.workspace.status_text_set(None)

    def wait_modal(self, context: bpy.types.Context, event: bpy.types.Event) -> set[str] | None:
        """The modal step while waiting: None once not waiting (the operator's own modal
        carries on), else the operator's return value."""
        if self._pending is None:
            return None
        if event.type == "ESC" and event.value == "PRESS":
            self._pending = None
            self._stop_waiting(context)
            self.report({"INFO"}, "Cancelled while the compiled kernels were prepared")
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        if not WARMUP.status.ready:
            self._show(context)
            return {"RUNNING_MODAL"}
        work, self._pending = self._pending, None
        self._stop_waiting(context)
        return work(context)
