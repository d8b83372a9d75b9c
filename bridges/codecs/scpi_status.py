"""The IEEE 488.2 status model as SCPI instruments report it: the bits of the Standard Event
Status Register (*ESR?, enabled by *ESE) and of the Status Byte (*STB?, service request
enable *SRE), and which event bit an error queue entry sets.

    ESR  bit 0 OPC  operation complete (*OPC)      bit 4 EXE  execution error (-200..-299)
         bit 1 RQC  request control                bit 5 CME  command error (-100..-199)
         bit 2 QYE  query error (-400..-499)       bit 6 URQ  user request
         bit 3 DDE  device-dependent error         bit 7 PON  power on
                    (-300..-399 and the device's own positive codes)
    STB  bit 2 EAV  error queue not empty (SCPI)   bit 5 ESB  ESR & ESE != 0
         bit 3 QUES questionable summary (SCPI)    bit 6 MSS  master summary: STB & SRE != 0
         bit 4 MAV  message available              bit 7 OPER operation summary (SCPI)

Sources: IEEE 488.2-1992 sections 11.2 and 11.5.1; SCPI-99 vol. 1 ch. 9 and vol. 2 ch. 21.
"""

from __future__ import annotations

ESR_OPC = 1 << 0
ESR_RQC = 1 << 1
ESR_QYE = 1 << 2
ESR_DDE = 1 << 3
ESR_EXE = 1 << 4
ESR_CME = 1 << 5
ESR_URQ = 1 << 6
ESR_PON = 1 << 7

STB_EAV = 1 << 2
STB_QUES = 1 << 3
STB_MAV = 1 << 4
STB_ESB = 1 << 5
STB_MSS = 1 << 6
STB_OPER = 1 << 7


def esr_bit(code: int) -> int:
    """The ESR bit an error queue entry with this code sets (0 for "No error")."""
    if code == 0:
        return 0
    if code > 0 or -399 <= code <= -300:
        return ESR_DDE
    if -199 <= code <= -100:
        return ESR_CME
    if -299 <= code <= -200:
        return ESR_EXE
    if -499 <= code <= -400:
        return ESR_QYE
    if -599 <= code <= -500:
        return ESR_PON
    if -699 <= code <= -600:
        return ESR_URQ
    if -799 <= code <= -700:
        return ESR_RQC
    if -899 <= code <= -800:
        return ESR_OPC
    return ESR_DDE


def status_byte(esr: int, ese: int, sre: int, *, errors: bool, mav: bool, ques: bool,
                oper: bool) -> int:
    """The status byte as *STB? reads it: bit 6 is the master summary (MSS), computed from
    the other bits and the service request enable."""
    stb = ((STB_EAV if errors else 0) | (STB_QUES if ques else 0) | (STB_MAV if mav else 0)
           | (STB_ESB if esr & ese else 0) | (STB_OPER if oper else 0))
    return stb | (STB_MSS if stb & sre & ~STB_MSS else 0)
