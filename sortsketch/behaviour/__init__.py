"""Your own behaviour, end to end: the driver contract (:mod:`.contract`), the behaviour
folder (:mod:`.folder`) and the sub-commands that write and check them (:mod:`.commands`)."""
