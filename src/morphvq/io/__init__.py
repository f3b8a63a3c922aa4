"""morphvq.io"""

__all__: list[str] = []
