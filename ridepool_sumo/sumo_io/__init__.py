"""Talking to SUMO's programs: where they are (:mod:`.binaries`), the command line every
simulation shares (:mod:`.command`) and one reader per SUMO output file (:mod:`.outputs`)."""
