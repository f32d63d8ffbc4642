# pyvisa-sim stand-in for a Keysight 33500B: identity and settings only (it cannot match a binary arb block).
spec: "1.1"
devices:
  ks33500b:
    eom:
      USB INSTR:
        q: "\n"
        r: "\n"
    error: ERROR
    dialogues:
      - q: "*IDN?"
        r: "Agilent Technologies,33522B,MY52800000,4.00-1.19-2.00-58-00"
      - q: "SYST:ERR?"
        r: '+0,"No error"'
      - q: "ABOR"
      - q: "*TRG"
    properties:
      function:
        default: "SIN"
        getter:
          q: "SOUR1:FUNC?"
          r: "{:s}"
        setter:
          q: "SOUR1:FUNC {:s}"
        specs:
          type: str
          valid: ["SIN", "DC", "ARB"]
      amplitude:
        default: 0.1
        getter:
          q: "SOUR1:VOLT?"
          r: "{:+.8E}"
        setter:
          q: "SOUR1:VOLT {}"
        specs:
          type: float
          min: 0.001
          max: 10
      offset:
        default: 0.0
        getter:
          q: "SOUR1:VOLT:OFFS?"
          r: "{:+.8E}"
        setter:
          q: "SOUR1:VOLT:OFFS {}"
        specs:
          type: float
      output:
        default: "1"
        getter:
          q: "OUTP1?"
          r: "{:s}"
        setter:
          q: "OUTP1 {:s}"
        specs:
          type: str
          valid: ["ON", "OFF", "1", "0"]
resources:
  USB0::0x0957::0x2807::MY52800000::INSTR:
    device: ks33500b
