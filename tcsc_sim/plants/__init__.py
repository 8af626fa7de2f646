"""Plant models behind the Simulator step API: classical multimachine and SMIB (Sec. 2.4-2.5),
the detailed 11-state machine with the IEEE Type I AVR, SMIB and multimachine (Sec. 2.2-2.3)."""
