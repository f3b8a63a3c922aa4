"""morphvq.evaluation"""

__all__: list[str] = []
