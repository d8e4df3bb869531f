"""Detectors beyond the study's (issue 5): each a :class:`~limbwatch.detect.base.Detector`.

* ``dense16`` (:mod:`.dense`): one autoencoder over all sixteen channels at a tick.
* ``conv1d`` (:mod:`.conv`): a causal windowed 1-D convolutional autoencoder.
* ``winstats`` (:mod:`.stats`): per-limb trailing-window means and standard deviations, Mahalanobis distance.
* ``pca`` and ``iforest`` (:mod:`.baselines`): PCA reconstruction and PyOD's IsolationForest.

Each also offers ``stream_scorer()``: an object with ``reset()`` and
``score(values (4, C), present (4,), gate) -> (4,)`` that gives, tick by tick, the
numbers ``score_trial`` gives for a whole trial (used by the streaming Diagnoser).
Torch is needed to train the autoencoders and PyOD to train ``iforest``; scoring is NumPy.
"""
