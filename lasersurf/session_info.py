"""What a recorded session holds, in the lines ``lasersurf info`` prints (and the web view shows)."""

from __future__ import annotations

from lasersurf.acquisition.session import SessionReader


def info_lines(reader: SessionReader, *, verified: bool = False) -> list[str]:
    """The summary of a session: scan, plan, devices, captures, and whether (and how) to resume it.

    Parameters
    ----------
    reader : SessionReader
    verified : bool
        The frames were checked against their hashes (``reader.verify()``), say so.
    """
    start, plan = reader.start, reader.plan
    done = reader.completed_steps()
    lines = [
        f"session {reader.directory}",
        f"  scan {start.uid}, format {start.format_version}, recorded by {start.software.get('name', '?')} "
        f"{start.software.get('version', '?')}",
        f"  plan: {plan.step_count} steps of {plan.step_angle:.4g} deg from {plan.start_deg:g} deg, "
        f"lasers {', '.join(map(str, plan.lasers)) or 'none'}, background {'on' if plan.background else 'off'}",
        f"  board: {start.board.get('name', start.board.get('port', '?'))}; camera: "
        f"{start.camera.get('width', '?')} x {start.camera.get('height', '?')}",
        f"  rig model: {'recorded' if start.rig else 'none (replay needs --calibration)'}",
        f"  {len(reader.events)} captures, {len(done)} of {plan.step_count} steps complete"
        + (f", {len(reader.resumes)} resume(s)" if reader.resumes else "")
        + (", frames verified" if verified else ""),
    ]
    if reader.torn_bytes:
        lines.append(f"  a torn last line ({reader.torn_bytes} bytes) was ignored")
    if reader.complete and reader.stop is not None:
        lines.append(f"  complete: stop {reader.stop.exit_status}")
    else:
        status = f"stopped: {reader.stop.exit_status} ({reader.stop.reason})" if reader.stop else "interrupted (no stop)"
        lines.append(f"  incomplete, {status}; first incomplete step {reader.first_incomplete_step()}")
        lines.append(f"  continue it with: lasersurf scan ... --resume {reader.directory} -o OUTDIR")
    return lines
