## rosdoc2 (the ROS documentation builder) settings: `rosdoc2 build --package-path .`
## builds the Sphinx site of docs/ (its conf.py, the Markdown pages, the API reference);
## docs/testing.md says what it gives.
type: 'rosdoc2 config'
version: 1

---

settings:
    # a Python package: no C/C++ API, no package index page of rosdoc2's own
    generate_package_index: false
    always_run_doxygen: false
    always_run_sphinx_apidoc: false

builders:
    - sphinx: {
        name: 'stl_pi2_ros',
        sphinx_sourcedir: 'docs/',
        output_dir: ''
    }
