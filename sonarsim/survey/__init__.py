"""Survey lines: their spec (``spec``: ``SwathConfig``, ``SurveySpec``), the swath renderer and its
kernels, the survey store and its schema, view crops for the classifier (``views``), mosaics,
figures and the XTF writer. May import ``core``, ``physics``, ``world``, ``oid`` and the
store format of ``sonarsim.dataset``.
"""
