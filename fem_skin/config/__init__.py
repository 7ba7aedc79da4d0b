"""Scene input rules, the bottom of the runtime: ``schema`` (the validators every scene key goes
through and ``SceneError``, one line naming the file and key), ``expressions`` (the only place a
scene's text becomes a computation: a whitelisted numpy expression compiler, no ``eval``),
``fields`` (expressions evaluated at points and times, named vertex groups)."""
