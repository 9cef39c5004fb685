"""Ways to move the axis and record it, behind one protocol (:mod:`.path`): the program
table (:mod:`.table`) and CSP over PDOs (:mod:`.csp`); :mod:`.select` picks one."""
