"""The dataset layer of learn (the layers: learn/__init__.py)."""
