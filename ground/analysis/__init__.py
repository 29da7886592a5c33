"""Post-flight analysis and reports of logged flights (``hfv analyze``, ``hfv report``).

``logdata`` (a tlog read into arrays, and the summary of ``hfv sim``'s keys), ``report`` (the
summary and figures of one logged flight), ``plots`` (figures like the paper's Figs 4-10),
``analyze`` (from the twin's residuals to the effects its model lacks), ``effects`` (the
candidate library and the selection) and ``sensor_bias`` (constant sensor biases). They read
tlogs; they open no socket and run no process.
"""
