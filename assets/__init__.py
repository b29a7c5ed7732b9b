"""The shipped files, installed as the package ``sonarsim_assets`` (``setup.py`` maps this folder).

Nothing here is code: locate the files with :func:`sonarsim.core.shipped.assets_dir`.
"""
