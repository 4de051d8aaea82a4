"""Reports: the HTML/PDF document, figures, provenance and one section per stage."""
