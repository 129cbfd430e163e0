"""The labelling page (`python -m train.label DIR`): grasp rectangles drawn in the browser on captured frames,
with the model's proposals to accept or reject, saved in the Cornell layout the readers take.

`store` holds the frames and their files (checks and atomic writes), `proposals` runs the model, `server`
is the Flask app, and `static/` the page itself (plain HTML, CSS and JavaScript: no CDN, no build step).
"""
