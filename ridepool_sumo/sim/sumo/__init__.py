"""The SUMO backend (:class:`~.backend.SumoBackend`), one job a module: the set-up and command
line (:mod:`.session`), the books' records and rules (:mod:`.books`), the link times
(:mod:`.planning_times`), the jam rules (:mod:`.jams`), one taxi's state (:mod:`.taxi_state`), and
what the outputs say (:mod:`.statistics`). How SUMO is driven: ``docs/sumo.md``."""
