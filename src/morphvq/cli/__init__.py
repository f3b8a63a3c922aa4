"""morphvq.cli"""

__all__: list[str] = []
