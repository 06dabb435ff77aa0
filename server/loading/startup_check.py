"""``fdp check`` on the faces the server loads at start-up: its errors said loudly, one line each.

A face with an error still loads (the user may want to see it), but it animates wrongly: a
closed mouth opens with a crease, a missing FAPU point makes FAPs move nothing. Saying so at
start-up, where the person who typed ``facecast serve --mesh`` is looking, saves them from
finding out in the browser. Warnings and notes stay for ``facecast fdp check`` to show.
"""

from __future__ import annotations

import logging
from pathlib import Path

from server.core.fdp.check import Finding, Severity, check_fdp
from server.core.mesh import Mesh

log = logging.getLogger(__name__)


def error_lines(face_id: str, findings: list[Finding], mesh: Path, fdp: Path) -> list[str]:
    """One line per error finding, then what to run to see everything (none: no errors)."""
    errors = [f for f in findings if f.severity is Severity.ERROR]
    lines = []
    for finding in errors:
        where = f", FP {finding.point}" if finding.point else ""
        lines.append(
            f"face {face_id}: fdp check error ({finding.code}{where}): {finding.message}; "
            f"fix: {finding.fix}"
        )
    if errors:
        lines.append(
            f"face {face_id} is served but animates wrongly until the {len(errors)} error(s) "
            f"above are fixed; details: facecast fdp check {mesh} {fdp}"
        )
    return lines


def warn_fdp_errors(face_id: str, mesh: Mesh, mesh_path: Path, fdp_path: Path) -> list[str]:
    """Lint the face (``mesh`` as loaded, the FDP file again) and log its errors as warnings
    (stderr); returns the lines. A check that itself fails is logged and ignored: it must
    never keep a face that loaded from being served."""
    try:
        findings = check_fdp(mesh, fdp_path)
    except Exception as exc:  # the face loaded: the lint is advice, not a gate
        log.warning("face %s: fdp check could not run (%s)", face_id, exc)
        return []
    lines = error_lines(face_id, findings, mesh_path, fdp_path)
    for line in lines:
        log.warning("%s", line)
    return lines
