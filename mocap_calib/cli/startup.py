"""The command's start-up with the cyclic garbage collector paused.

A cold ``calibrate --static --wand`` process makes ~170,000 long-lived objects before
its first real computation: the modules it imports and numba's typing and target
registries, built at the first compiled kernel's call (in the static frame's stage). The
collector scanned them over and over meanwhile: on paper4 278 young, 25 middle and 2 full
collections, 0.28-0.6 s of the command at load 6-8 (``gc.callbacks``); with them frozen
after that stage, 43 young and 3 middle ones in the rest of the command, 0.02 s.

So the process's entry point (:func:`mocap_calib.cli.app.run`) calls :func:`pause`, and
:func:`start_up_done` moves every object made until then to the permanent generation
(``gc.freeze``: never scanned again, as they live as long as the process) and resumes
the collector: at once after the arguments were parsed for every command but
``calibrate``, which calls it when the pipeline's second stage starts (the static
frame's kernels loaded), at the latest when the pipeline or the command ends, and at once
on its bag and wand-only paths. The collector only frees reference cycles (the rest is freed
when its last reference goes): paused, a start-up keeps its cyclic garbage a little
longer; peak memory measured equal (paper4 212 MiB). In-process callers of
:func:`~mocap_calib.cli.app.main` (the tests) never pause it: then :func:`start_up_done`
does nothing.
"""

from __future__ import annotations

import gc

__all__ = ['pause', 'start_up_done']

_STATE = {'paused': False}


def pause() -> None:
    """Pause the cyclic garbage collector until :func:`start_up_done` (if it runs)."""
    if gc.isenabled():
        gc.disable()
        _STATE['paused'] = True


def start_up_done() -> None:
    """Freeze the objects made so far and resume the collector :func:`pause` paused.

    Idempotent; nothing when :func:`pause` did not pause it.
    """
    if _STATE['paused']:
        _STATE['paused'] = False
        gc.freeze()
        gc.enable()
