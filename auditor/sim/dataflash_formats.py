"""ArduPilot DataFlash formats copied from a real ArduCopter 4.4 EKF3 SITL log.

Source: masterthesis-target-system__baseline_20260406_010254__00000001.BIN (wlichon/masterthesis-target-system,
MIT; ArduCopter V4.4.4 (865cffa5), EKF3, SIM/SIM2).  Each entry is that log's FMT record
(type id, length, format, columns) and its FMTU record (unit ids, multiplier ids); UNIT and MULT are
its unit and multiplier tables.  Note XKF4 SV..SVT are the pre-PR-#27711 ``c`` (int16 x100) form.
"""

# name: (type_id, length, format, columns, units, mults)
FORMATS: dict[str, tuple[int, int, str, str, str | None, str | None]] = {
    'FMT': (128, 89, 'BBnNZ', 'Type,Length,Name,Format,Columns', '-b---', '-----'),
    'UNIT': (114, 76, 'QbZ', 'TimeUS,Id,Label', 's--', 'F--'),
    'FMTU': (113, 44, 'QBNN', 'TimeUS,FmtType,UnitIds,MultIds', 's---', 'F---'),
    'MULT': (115, 20, 'Qbd', 'TimeUS,Id,Mult', 's--', 'F--'),
    'PARM': (32, 35, 'QNff', 'TimeUS,Name,Value,Default', 's---', 'F---'),
    'GPS': (89, 51, 'QBBIHBcLLeffffB', 'TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U', 's#---SmDUmnhnh-', 'F----0BGGB000--'),
    'XKY0': (57, 60, 'QBffffffffffff', 'TimeUS,C,YC,YCS,Y0,Y1,Y2,Y3,Y4,W0,W1,W2,W3,W4', 's#hdhhhhh-----', 'F-000000000000'),
    'GPA': (90, 35, 'QBCCCCfBIHf', 'TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und', 's#mmmnd-ssm', 'F-BBBB0-CC0'),
    'MSG': (59, 75, 'QZ', 'TimeUS,Message', 's-', 'F-'),
    'BARO': (64, 39, 'QBffcfIffB', 'TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health', 's#mPOnsmO-', 'F-00B0C?0-'),
    'MODE': (117, 14, 'QMBB', 'TimeUS,Mode,ModeNum,Rsn', 's---', 'F---'),
    'SIM': (75, 45, 'QccCfLLffff', 'TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4', 'sddhmDU????', 'FBBB0GG????'),
    'IMU': (162, 54, 'QBffffffIIfBBHH', 'TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz', 's#EEEooo--O--zz', 'F-000000-----00'),
    'XKF1': (44, 56, 'QBccCfffffffccce', 'TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH', 's#ddhnnnnmmmkkkm', 'F-BBB0000000BBBB'),
    'XKF2': (45, 46, 'QBccccchhhhhhfff', 'TimeUS,C,AX,AY,AZ,VWN,VWE,MN,ME,MD,MX,MY,MZ,IDX,IDY,IS', 's#---nnGGGGGGoor', 'F----BBCCCCCC000'),
    'XKF3': (46, 42, 'QBcccccchhhccff', 'TimeUS,C,IVN,IVE,IVD,IPN,IPE,IPD,IMX,IMY,IMZ,IYAW,IVT,RErr,ErSc', 's#nnnmmmGGGd?--', 'F-BBBBBBCCCBB00'),
    'XKF4': (47, 44, 'QBcccccfffHBIHb', 'TimeUS,C,SV,SP,SH,SM,SVT,errRP,OFN,OFE,FS,TS,SS,GPS,PI', 's#------mm-----', 'F-------??-----'),
    'XKF5': (48, 41, 'QBBhhhcccCCfff', 'TimeUS,C,NI,FIX,FIY,AFI,HAGL,offset,RI,rng,Herr,eAng,eVel,ePos', 's#----m???mrnm', 'F-----BBBBB000'),
    'XKFS': (51, 17, 'QBBBBBB', 'TimeUS,C,MI,BI,GI,AI,SS', 's#-----', 'F------'),
    'XKQ': (52, 28, 'QBffff', 'TimeUS,C,Q1,Q2,Q3,Q4', 's#????', 'F-????'),
    'XKV1': (55, 60, 'QBffffffffffff', 'TimeUS,C,V00,V01,V02,V03,V04,V05,V06,V07,V08,V09,V10,V11', 's#------------', 'F-------------'),
    'XKV2': (56, 60, 'QBffffffffffff', 'TimeUS,C,V12,V13,V14,V15,V16,V17,V18,V19,V20,V21,V22,V23', 's#------------', 'F-------------'),
    'ATT': (70, 28, 'QccccCCCCB', 'TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw,AEKF', 'sddddhhdh-', 'FBBBBBBBB-'),
    'ORGN': (71, 24, 'QBLLe', 'TimeUS,Type,Lat,Lng,Alt', 's#DUm', 'F-GGB'),
    'EV': (180, 12, 'QB', 'TimeUS,Id', 's-', 'F-'),
    'VER': (200, 89, 'QBHBBBBIZHB', 'TimeUS,BT,BST,Maj,Min,Pat,FWT,GH,FWS,APJ,BU', 's----------', 'F----------'),
    'SIM2': (253, 51, 'Qdddffff', 'TimeUS,PN,PE,PD,VN,VE,VD,As', 's???????', 'F???????'),
}

UNITS: list[tuple[str, str]] = [('-', ''), ('?', 'UNKNOWN'), ('A', 'A'), ('a', 'Ah'), ('d', 'deg'), ('b', 'B'), ('k', 'deg/s'), ('D', 'deglatitude'), ('e', 'deg/s/s'), ('E', 'rad/s'), ('G', 'Gauss'), ('h', 'degheading'), ('i', 'A.s'), ('J', 'W.s'), ('l', 'l'), ('L', 'rad/s/s'), ('m', 'm'), ('n', 'm/s'), ('o', 'm/s/s'), ('O', 'degC'), ('%', '%'), ('S', 'satellites'), ('s', 's'), ('q', 'rpm'), ('r', 'rad'), ('U', 'deglongitude'), ('u', 'ppm'), ('v', 'V'), ('P', 'Pa'), ('w', 'Ohm'), ('W', 'Watt'), ('X', 'W.h'), ('y', 'l/s'), ('Y', 'us'), ('z', 'Hz'), ('#', 'instance')]

MULTS: list[tuple[str, float]] = [('-', 0.0), ('?', 1.0), ('2', 100.0), ('1', 10.0), ('0', 1.0), ('A', 0.1), ('B', 0.01), ('C', 0.001), ('D', 0.0001), ('E', 1e-05), ('F', 1e-06), ('G', 1e-07), ('I', 1e-09), ('!', 3.6), ('/', 3600.0)]
