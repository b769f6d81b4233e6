version: 1
name: [unclosed
