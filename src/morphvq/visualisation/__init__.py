"""morphvq.visualisation"""

__all__: list[str] = []
