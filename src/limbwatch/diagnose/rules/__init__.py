"""The rules' arbiter of the :class:`~limbwatch.diagnose.diagnoser.Diagnoser`, one module per part.

Each module holds one part of the Diagnoser as a mixin class (the Diagnoser's methods, on its own fitted state):
the fit (:mod:`.fit`), the tick's evidence and sequential test (:mod:`.learned`), the lock and the tick's
verdict (:mod:`.lock`), the rules 7-10 (:mod:`.kind`, :mod:`.loss_signature`, :mod:`.joint_signature`,
:mod:`.ceiling`), the run over a trial (:mod:`.batch`), the stream (:mod:`.stream`) and ``diagnoser.json``
(:mod:`.persist`). The tests themselves (their statistics, levels and states) are the modules beside this
package (:mod:`..signature`, :mod:`..joint_signature`, :mod:`..ceiling`, :mod:`..kind`); the evidence arbiter's
sources, with their own contract, are :mod:`..sources`.
"""
