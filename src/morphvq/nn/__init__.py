"""morphvq.nn"""

__all__: list[str] = []
