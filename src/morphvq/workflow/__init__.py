"""End-to-end workflows over a work directory: prepare, train, landmark, evaluate, run, demo."""

__all__: list[str] = []
