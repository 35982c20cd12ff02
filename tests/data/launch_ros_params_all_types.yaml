/**:
  ros__parameters:
    a_bool: true
    a_bytes: !!binary |
      AAEC
    a_float: 1.5
    a_num_str: '1.0'
    a_str: text
    a_unicode: "\xE9\xC5"
    an_int: 3
    bools: !!python/tuple
    - true
    - false
    empty_str: ''
    floats: !!python/tuple
    - 1.0
    - 2.5
    ints: !!python/tuple
    - 1
    - 2
    mixed: !!python/tuple
    - 1.0
    - 2.5
    nested.x: 1
    nested.y: !!python/tuple
    - 0.5
    strs: !!python/tuple
    - a
    - b
    subst_list: '[1, 2]'
    typed: '5'
    yes_str: 'yes'
