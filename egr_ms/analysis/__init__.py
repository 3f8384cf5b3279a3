"""The analysis of evaluation records: the paper's statistics (``stats``), tables and figures (``tables``), the report
over records (``report``) and the study's headline with a verdict per claim (``study``). Reads records only."""
