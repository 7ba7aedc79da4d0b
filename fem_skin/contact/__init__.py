"""IPC contact (Li et al. 2020) through ipctk: rigid animated bones, the barrier term, continuous
collision detection as a Newton line-search filter, and start-state intersection handling.

Imported only by the ``contact`` effect, so a scene without contact never loads ipctk.
"""
