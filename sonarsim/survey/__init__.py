"""Survey lines: their spec (``spec``: ``SwathConfig``, ``SurveySpec``), the swath renderer and its
kernels, the survey store and its schema, view crops for the classifier (``views``), mosaics,
figures, the XTF writer and a scenario file's survey (``scenario``). May import ``core``,
``physics``, ``world``, ``oid`` and the store format of ``sonarsim.dataset``.
"""
