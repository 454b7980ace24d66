"""Session documents: the consumer base dispatches by document name."""

from __future__ import annotations

import pytest

from lasersurf.acquisition.documents import DocumentRouter, Event, Resume, SessionFormatError, Start, Stop


class Seen(DocumentRouter):
    def __init__(self) -> None:
        self.names: list[str] = []

    def start(self, doc: Start) -> None:
        self.names.append(f"start {doc.uid}")

    def event(self, doc: Event) -> None:
        self.names.append(f"event {doc.seq}")

    def stop(self, doc: Stop) -> None:
        self.names.append(f"stop {doc.exit_status}")


def test_router_calls_the_method_named_by_the_document() -> None:
    seen = Seen()
    docs = [Start(uid="u", time=0.0, plan={}, board={}, camera={}),
            Event(seq=1, step=0, laser=0, commanded_deg=0.0, angle_deg=0.0, frame="f.png", sha256="0" * 64,
                  timestamp=0.0),
            Resume(time=1.0, from_step=0, next_seq=2),  # not overridden: ignored
            Stop(time=2.0, exit_status="success", reason="", events=1)]
    for doc in docs:
        seen(doc)
    assert seen.names == ["start u", "event 1", "stop success"]


def test_router_refuses_a_name_it_has_no_method_for() -> None:
    class Odd:
        name = "descriptor"

    with pytest.raises(SessionFormatError, match="document name: expected one of"):
        DocumentRouter()(Odd())  # type: ignore[arg-type]
