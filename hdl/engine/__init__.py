"""The particle engine's components, composed by ``hdl.top.ParticleEngine``.

==============  ==========================================================================
``store``       ``ParticleStore``: the particles and their kinds, one memory per lane
``sequencer``   ``Sequencer``: a run's bookkeeping; streams the stored particles into ``Lanes``
``collector``   ``ResultCollector``: the datapath's results into the result store, beat by beat
``summaries``   ``Summaries``: per-kind max log L, counts and flag counts of the last run
``controller``  ``Controller``: the command state machine (checks, loads, RUN, reads)
``responder``   ``Responder``: serialises a response (header, status, records) into frames
==============  ==========================================================================

Every check is registered before it acts and every data register stays without reset,
as in the single-module engine these were split from (the design closes at 60 MHz with a
thin margin): a component boundary adds no logic.
"""
from .collector import ResultCollector, beat_layout
from .controller import Controller, length_tests_layout
from .responder import Responder, Source, response_layout
from .sequencer import Sequencer
from .store import ParticleStore
from .summaries import Summaries

__all__ = ["ParticleStore", "Sequencer", "ResultCollector", "beat_layout", "Summaries",
           "Controller", "length_tests_layout", "Responder", "Source", "response_layout"]
