"""`ebtl ui`: a local, read-only web view of a results database (Flask; the optional extra ``ebtl[ui]``)."""
